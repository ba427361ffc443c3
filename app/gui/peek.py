"""`python -m app.gui.peek RUN_DIR OUT.npz`: the Training panel's prediction preview, in its own process.

Predicts the first validation utterance of a run's corpus with the run's current best weights and writes
`uid`, `pred` and `truth` (frames x targets, real units: deg, mm) to an .npz. The panel starts it as a
QProcess, so torch is never imported, and no model is loaded, in the GUI process. No Qt here.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def predict_first_val(run_dir: str | Path) -> tuple[str, np.ndarray, np.ndarray, list[str]]:
    """(uid, prediction, truth, target column names) of a run's first validation utterance."""
    from learning.corpus_reader import Corpus
    from learning.predict import load_run, predict_corpus
    from learning.train import data_filter, selections

    run = load_run(run_dir)
    with Corpus(run.config["corpus"]) as c:
        role, subject = data_filter(dict(run.config), c)
        uid = c.select("val", role=role, subject=subject)[0]
    r = predict_corpus(run, run.config["corpus"], "val", samples=1, uids=[uid])[uid]
    pred = r["pred"][0] if r["pred"].ndim == 3 else r["pred"]
    _, targets = selections(run.config)
    return uid, np.asarray(pred, np.float32), np.asarray(r["truth"], np.float32), column_names(targets, pred.shape[1])


def column_names(targets: list, width: int) -> list[str]:
    """A name per predicted column: the pose axes by name (nod, yaw, roll, tx, ty, tz), PCA weights by index."""
    from learning.corpus import AXES

    names: list[str] = []
    for sel in targets:
        if sel.stream == "pose":
            names += [AXES[c] for c in (sel.columns if sel.columns is not None else range(len(AXES)))]
        else:
            names += [f"{sel.stream} {c}" for c in (sel.columns or range(width - len(names)))]
    return names[:width]


def main(argv: list[str] | None = None) -> int:
    """Write the preview .npz; a one-line error and exit 1 when the run or corpus cannot be read."""
    from geometry.errors import InputError

    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m app.gui.peek RUN_DIR OUT.npz", file=sys.stderr)
        return 2
    try:
        uid, pred, truth, targets = predict_first_val(args[0])
    except (InputError, OSError, KeyError, ValueError) as e:
        print(f"peek: error: {e}", file=sys.stderr)
        return 1
    np.savez(args[1], uid=np.array(uid), pred=pred, truth=truth, targets=np.array(targets))
    return 0


if __name__ == "__main__":
    sys.exit(main())
