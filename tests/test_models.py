"""Model shapes, thesis sizes (parameter counts from the LSTM formula), bidirectionality, CVAE sampling."""

from __future__ import annotations

import pytest
import torch

from geometry.errors import InputError
from learning.models import registry
from learning.models.blstm import BLSTMRegressor
from learning.models.cvae import CVAE, kl_divergence
from learning.models.joint import ForkedJoint


def lstm_params(d_in: int, h: int) -> int:
    """Parameters of one bidirectional LSTM layer (PyTorch keeps two bias vectors per gate set)."""
    return 2 * (4 * h * (d_in + h) + 8 * h)


def test_speaker_blstm_has_thesis_size():
    m = BLSTMRegressor(40, 3)
    expected = lstm_params(40, 32) + 2 * lstm_params(64, 32) + 64 * 3 + 3
    assert sum(p.numel() for p in m.parameters()) == expected
    assert m.stack.drop.p == 0.5


@pytest.mark.parametrize("T", [29, 129, 301])
def test_blstm_runs_on_any_length(T):
    torch.manual_seed(0)
    assert BLSTMRegressor(40, 3, [8, 8]).eval()(torch.randn(2, T, 40)).shape == (2, T, 3)


def test_blstm_is_bidirectional():
    """The output at the first step depends on the last input (a forward-only LSTM's would not)."""
    torch.manual_seed(0)
    m = BLSTMRegressor(4, 2, [8, 8]).eval()
    x = torch.randn(1, 30, 4, requires_grad=True)
    m(x)[0, 0].sum().backward()
    assert float(x.grad[0, -1].abs().sum()) > 0


def test_cvae_sizes_and_samples_differ():
    torch.manual_seed(0)
    m = CVAE(40, 6).eval()
    assert [l.hidden_size for l in m.encoder.layers] == [128, 64, 32] == [l.hidden_size for l in m.decoder.layers]
    assert m.latent == 6 and m.encoder.layers[0].input_size == 46 and m.decoder.layers[0].input_size == 46
    s = m.sample(torch.randn(50, 40), 5, generator=torch.Generator().manual_seed(1))
    assert s.shape == (5, 50, 6)
    assert float(s.std(0).mean()) > 0
    y, mu, logvar = m(torch.randn(3, 50, 40), torch.randn(3, 50, 6))
    assert y.shape == (3, 50, 6) and mu.shape == (3, 6)


def test_kl_matches_closed_form():
    mu, logvar = torch.tensor([[1.0, 0.0]]), torch.tensor([[0.0, torch.log(torch.tensor(4.0))]])
    # KL(N(1,1)||N(0,1)) = 0.5; KL(N(0,4)||N(0,1)) = 0.5 (4 - 1 - ln 4)
    expected = 0.5 + 0.5 * (4 - 1 - torch.log(torch.tensor(4.0)))
    assert torch.allclose(kl_divergence(mu, logvar), expected[None])


def test_joint_fork_shapes():
    torch.manual_seed(0)
    m = ForkedJoint(40, 8, 6).eval()
    assert [l.hidden_size for l in m.trunk.layers] == [256, 128, 96, 64, 32]
    assert [l.hidden_size for l in m.fork.layers] == [32, 32]
    assert m(torch.randn(2, 35, 40)).shape == (2, 35, 14)


def test_registry_builds_every_kind_and_refuses_unknown():
    for name, k in registry.KINDS.items():
        widths = [8 if s.stream == "pca" else (len(s.columns) if s.columns else 6) for s in k.targets]
        m = registry.build({"model": name, "hidden": [8, 8]}, 40, widths).eval()
        out = m.sample(torch.randn(20, 40), 2) if k.arch == "cvae" else m(torch.randn(1, 20, 40))
        assert out.shape[-1] == sum(widths)
    with pytest.raises(InputError, match="unknown model"):
        registry.kind("transformer")
