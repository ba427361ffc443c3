"""TextGrid import/export and pocketsphinx forced alignment against MFA's reference alignments."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from capture.textgrid import read_textgrid, write_textgrid
from geometry.errors import InputError
from learning.features.phones import PHONE_LABELS, map_intervals, missing_words

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "speech"
MFA = DATA / "mfa-test-corpus"
needs_data = pytest.mark.skipif(not MFA.is_dir(), reason="../shared/data absent")


def boundary_hits(ref_phones, hyp_phones, tol_s: float) -> float:
    """Fraction of reference phone boundaries (edges of non-silent phones) with a hypothesis boundary
    within tol_s."""
    ref = sorted({round(t, 4) for s, e, lab in ref_phones if lab.strip() and lab not in ("sil", "sp")
                  for t in (s, e)})
    hyp = np.array(sorted({t for s, e, _ in hyp_phones for t in (s, e)}))
    d = np.abs(np.array(ref)[:, None] - hyp[None, :]).min(axis=1)
    return float(np.mean(d <= tol_s + 1e-9))


def test_textgrid_round_trip_long_and_short(tmp_path):
    tiers = {"words": [(0.0, 0.5, "hello"), (0.5, 1.0, "world")],
             "phones": [(0.0, 0.2, "HH"), (0.2, 0.5, "AH0"), (0.5, 1.0, "W")]}
    for fmt in ("long", "short"):
        p = write_textgrid(tmp_path / f"x_{fmt}.TextGrid", tiers, 1.2, fmt=fmt)
        tg = read_textgrid(p)
        assert abs(tg.duration_s - 1.2) < 1e-9
        assert [x for x in tg.words if x[2]] == tiers["words"]
        assert [x for x in tg.phones if x[2]] == tiers["phones"]
        assert tg.phones[-1] == (1.0, 1.2, "")  # silence kept as an empty interval


def test_bad_textgrid_names_the_file(tmp_path):
    bad = tmp_path / "broken.TextGrid"
    bad.write_text('File type = "ooTextFile"\nObject class = "TextGrid"\n\nxmin = 0\nxmax = oops\n')
    with pytest.raises(InputError, match="broken.TextGrid"):
        read_textgrid(bad)
    with pytest.raises(InputError, match="not found"):
        read_textgrid(tmp_path / "none.TextGrid")


def test_missing_words_are_named():
    assert missing_words("we're just yknow <VOCNOISE> flurbogastic words".split()) == ["yknow", "flurbogastic"]


@needs_data
@pytest.mark.parametrize("name", ["acoustic_corpus", "cold_corpus", "cold_corpus3", "mfa_michael"])
def test_mfa_textgrids_import_with_every_phone_mapped(name):
    tg = read_textgrid(MFA / f"{name}.TextGrid")
    mapped, unmapped = map_intervals(tg.phones, tg.words or [])
    assert unmapped == []
    assert all(p in PHONE_LABELS for *_, p in mapped)
    assert sum(p not in ("sil", "sp") for *_, p in mapped) >= 15
    if name == "mfa_michael":  # IPA phones: stress restored from the CMU entry of "montreal"
        labels = [p for *_, p in mapped]
        assert labels[:8] == ["M", "AA2", "N", "T", "R", "IY0", "AO1", "L"]


@needs_data
def test_transcript_only_textgrid_imports():
    tg = read_textgrid(MFA / "61-70968-0000.TextGrid")
    assert tg.phones is None and len(tg.tiers) == 1
    assert "WIZARD" in next(iter(tg.tiers.values()))[0][2]


@needs_data
@pytest.mark.slow
def test_pocketsphinx_alignment_matches_reference_boundaries(tmp_path):
    from learning.features.align import align_file, write_alignment

    within20, within40 = [], []
    for name in ("acoustic_corpus", "cold_corpus", "cold_corpus3"):
        al = align_file(MFA / f"{name}.wav", MFA / f"{name}.lab")
        ref = read_textgrid(MFA / f"{name}.TextGrid").phones
        within20.append(boundary_hits(ref, al.phones, 0.020))
        within40.append(boundary_hits(ref, al.phones, 0.040))
        assert all(p in PHONE_LABELS for *_, p in al.phones)
        assert any(p[-1] in "12" for *_, p in al.phones)  # stress restored
        if name == "acoustic_corpus":
            assert al.oov == ["yknow"]
        out = write_alignment(al, tmp_path / f"{name}.TextGrid")
        back = read_textgrid(out)
        assert [w for w in back.words if w[2]][0][2] in ("this", "uh", "alright")
    assert min(within20) >= 0.75, within20
    assert min(within40) >= 0.90, within40
