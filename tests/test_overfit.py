"""The overfitting flag of a training run (learning.train.overfit_flag) on loss histories with a known answer."""

from __future__ import annotations

import pytest

pytest.importorskip("torch")
from learning.train import overfit_flag  # noqa: E402


def _hist(train: list[float], val: list[float]) -> list[dict]:
    return [{"epoch": i + 1, "train_loss": t, "val_loss": v, "lr": 1e-3}
            for i, (t, v) in enumerate(zip(train, val, strict=True))]


def test_best_epoch_first_is_flagged():
    # the demo's BLSTM as the issue saw it: best validation 1.53 at epoch 1, rising after, training falling
    h = _hist([1.2 - 0.05 * i for i in range(13)], [1.53 + 0.04 * i for i in range(13)])
    flag = overfit_flag(h, best_epoch=1, patience=12)
    assert flag is not None and flag["rule"] == "best_epoch_first" and "first epoch (1.53)" in flag["reason"]
    assert "12 later epochs" in flag["reason"]


def test_validation_rising_while_training_falls_is_flagged():
    val = [1.0, 0.8, 0.6, 0.55, 0.58, 0.62, 0.66, 0.7]
    h = _hist([1.0 - 0.1 * i for i in range(8)], val)
    flag = overfit_flag(h, best_epoch=4, patience=4)
    assert flag is not None and flag["rule"] == "val_rises_train_falls"
    assert "0.58 -> 0.7" in flag["reason"]


def test_a_run_that_learns_is_not_flagged():
    h = _hist([1.0 - 0.08 * i for i in range(10)], [1.1 - 0.07 * i for i in range(10)])
    assert overfit_flag(h, best_epoch=10, patience=5) is None
    # a plateau after learning (early stopping's usual end), noise within 5 % of the best: not overfitting
    flat = _hist([1.0 - 0.05 * i for i in range(10)], [1.0, 0.8, 0.6, 0.5, 0.5, 0.51, 0.5, 0.505, 0.51, 0.51])
    assert overfit_flag(flat, best_epoch=5, patience=5) is None
    assert overfit_flag(_hist([1.0], [1.0]), best_epoch=1, patience=5) is None   # one epoch: nothing to judge
