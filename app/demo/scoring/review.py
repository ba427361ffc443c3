"""Demo step `review`: score the trained runs beside every null and write the HTML report."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from app.jobs.base import JobContext


def demo_step(project: Any, ctx: JobContext, state: dict[str, Any]) -> dict[str, float] | None:
    """scores.review: pooled CCA / RMSE of the speaker BLSTM vs every null and the margins; writes the report."""
    from app.jobs import report
    from app.jobs.stage import execute

    runs = {k: v for k, v in (state.get("runs") or {}).items() if v and Path(v).exists()}
    corpus = state.get("corpus")
    if not runs or not corpus or not Path(corpus).exists():
        return None
    samples = 20 if state.get("size") == "tiny" else 100
    # the report stage (exports/report/report.html), which evaluates through the evaluate stage: both are
    # recorded, so the Stages tree says "done" and the Review panel opens on this evaluation
    res = execute("report", ctx, project, report.Settings(runs=list(runs.values()), corpus=str(corpus),
                                                          samples=samples, seed=int(state.get("seed", 0))))
    state["report"] = res.report
    ctx.event(stage="review", report=res.report)
    by_key = {k: res.results[Path(v).resolve().name] for k, v in runs.items()}
    key = "blstm" if "blstm" in by_key else next(iter(by_key))
    s = by_key[key]["summary"]
    m = s["margins"]
    scores = {
        "blstm_pooled_cca": s["cca_pooled"], "blstm_rmse_deg": s["rmse_deg"],
        "blstm_cca_per_utterance": s["cca_per_utterance"],
        "best_null_pooled_cca": m["cca_pooled"]["best_null_value"],
        "best_null_rmse_deg": m["rmse_deg"]["best_null_value"],
        "cca_pooled_margin": m["cca_pooled"]["margin"], "rmse_deg_margin": m["rmse_deg"]["margin"],
        "beats_every_null_cca": bool(m["cca_pooled"]["margin"] > 0),
        "beats_every_null_rmse": bool(m["rmse_deg"]["margin"] > 0),
        "smooth_random_cca_per_utterance": s["smooth_random_cca_per_utterance"]["mean"],
        "permutation_p_cca_pooled": s["permutation"]["cca_pooled"]["p"],
    }
    scores.update(_diversity_scores(by_key))
    state["verdicts"] = {k: r["summary"].get("verdict") for k, r in by_key.items()}
    return scores


def _diversity_scores(results: dict[str, Any]) -> dict[str, float]:
    """CVAE spread beside the truth's per-utterance std, Fréchet distances of CVAE and BLSTM, CVAE RMSE vs null."""
    out: dict[str, float] = {}
    if "blstm" in results:
        out["blstm_frechet_pose_velocity"] = results["blstm"]["summary"]["diversity"]["frechet_pose_velocity"]
    if "cvae" in results:
        cs = results["cvae"]["summary"]
        d = cs["diversity"]
        out.update(cvae_pooled_cca=cs["cca_pooled"],
                   cvae_diversity_across_samples_deg=cs.get("diversity_across_samples", float("nan")),
                   cvae_sample_std_deg=d["sample_std_deg"], truth_utterance_std_deg=d["truth_std_deg"],
                   cvae_spread_ratio=d["spread_ratio"], cvae_frechet_pose_velocity=d["frechet_pose_velocity"],
                   cvae_frechet_sample_mean=d.get("frechet_sample_mean", float("nan")),
                   cvae_rmse_deg=cs["rmse_deg"], cvae_rmse_deg_sample_mean=d.get("rmse_deg_sample_mean", float("nan")),
                   cvae_rmse_deg_per_sample=d.get("rmse_deg_per_sample", float("nan")),
                   cvae_mean_pose_null_rmse_deg=cs["nulls"]["mean_pose"]["rmse_deg"])
    return out
