"""Demo step `corpus`: the generator's word/phone alignment written as TextGrids (standing in for the aligner),
then the demo corpus exported (pose from reconstruction when present, else from the ground truth)."""

from __future__ import annotations

from typing import Any

from app.demo.truth import corpus_truth
from app.jobs import corpus
from app.jobs.base import JobContext
from app.jobs.stage import execute
from capture.project import Project


def demo_step(project: Project, ctx: JobContext, state: dict[str, Any]) -> dict[str, float]:
    """Demo: export the demo corpus (pose from reconstruction when present, else ground truth)."""
    has_pose = all(project.store.exists(f"/takes/{t}/{s.name}/pose") for t in project.config.takes
                   for s in project.config.rig.subjects)
    # a demo-sized corpus (a few dozen utterances): hold out a quarter for testing, so the pooled scores and
    # the permutation test rest on several held-out speaker utterances rather than one or two
    small = len(project.config.takes) < 10
    st = corpus.Settings.for_project(project, pose_source="store" if has_pose else "groundtruth",
                                     seed=state.get("seed", 0), test_fraction=0.25 if small else None,
                                     val_fraction=0.15 if small else None)
    res = execute("corpus", ctx, project, st, truth=corpus_truth(project)).to_json()
    state["corpus"] = res["corpus"]
    return {"utterances": float(res["utterances"]), "frames": float(res["frames"]),
            "utterances_dropped_missing_pose": float(len(res["dropped_missing_pose"])),
            "utterances_split_at_missing_pose": float(len(res["split_at_missing_pose"])),
            "feature_frames_match": res["feature_frames_match"],
            "phones_mapped_fraction": res["phones_mapped_fraction"]}
