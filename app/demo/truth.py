"""The demo's ground truth for callers above the jobs (CLI, GUI, demo steps): loaded only for a demo project."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from capture.groundtruth import GT_FILE, GroundTruth, load


def is_demo(root: str | Path) -> bool:
    """Whether the project at `root` is a generated demo project (it carries a ground-truth file)."""
    return (Path(root) / GT_FILE).exists()


def demo_truth(project: Any) -> GroundTruth | None:
    """The ground truth of a demo project (a Project or its root folder), else None."""
    root = Path(getattr(project, "root", project))
    return load(root) if is_demo(root) else None


def write_truth_textgrids(project: Any, gt: GroundTruth, st: Any) -> int:
    """Demo projects: write the generator's word/phone alignment as TextGrids (if absent) for the corpus to import."""
    from app.jobs.corpus import textgrid_path
    from capture.textgrid import write_textgrid

    n = 0
    for take in gt.takes:
        for subject, phones in gt.phones.get(take, {}).items():
            p = textgrid_path(project, take, subject, st)
            if p.exists():
                continue
            dur = float(gt.frames[take] / project.config.rig.frame_rate)
            write_textgrid(p, {"words": gt.words[take].get(subject, []), "phones": phones}, dur)
            n += 1
    return n


def corpus_truth(project: Any) -> GroundTruth | None:
    """For a corpus export of a demo project: its ground truth, with its alignment written as TextGrids; else None."""
    from app.jobs.corpus import Settings

    gt = demo_truth(project)
    if gt is not None:
        write_truth_textgrids(project, gt, Settings.for_project(project))
    return gt


def stage_inputs(stage: str, project: Any) -> dict[str, Any]:
    """Extra keyword inputs of a stage's run() for a demo project (the corpus takes its ground truth), so the
    CLI and the GUI start a stage on a demo project the same way; {} for everything else."""
    if stage == "corpus" and is_demo(getattr(project, "root", project)):
        return {"truth": corpus_truth(project)}
    return {}
