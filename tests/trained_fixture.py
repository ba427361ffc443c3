"""A small trained project (session fixture): the small hand-built project, the synthetic corpus in its
exports/, two tiny BLSTM runs and their evaluation stored through the evaluate stage."""

from __future__ import annotations

import os

import pytest
from conftest import make_small_project
from test_train_fixture import make_corpus


@pytest.fixture(scope="session")
def trained_project(tmp_path_factory):
    """A project with a corpus and two runs: `learns` (val loss falling for 3 epochs) and `stuck` (a learning
    rate so small its weights never move: no later epoch improves on the first); each evaluated through the
    stage, `stuck` second and newest."""
    import torch

    from app.jobs import evaluate
    from app.jobs.base import JobContext
    from learning.train import make_config, train

    torch.set_num_threads(1)
    project = make_small_project(tmp_path_factory.mktemp("trained") / "p", frames=30)
    corpus = make_corpus(project.root / "exports" / "corpus.h5", n_utts=18, seed=1)
    runs = project.root / "models" / "runs"
    common = dict(hidden=[16, 16], window=29, max_windows=300, threads=1, batch_size=32)
    train(make_config(corpus, "blstm", epochs=3, **common), runs / "learns")
    train(make_config(corpus, "blstm", epochs=3, lr=1e-12, **common), runs / "stuck")   # weights never move
    later = (runs / "learns" / "summary.json").stat().st_mtime + 10
    os.utime(runs / "stuck" / "summary.json", (later, later))
    for name in ("learns", "stuck"):      # one at a time: the second adds to the stored evaluation
        evaluate.run(JobContext(), project, evaluate.Settings(runs=[str(runs / name)], corpus=str(corpus)))
    return project
