"""Demo steps and the scorers against ground truth, one module per demo score key (app/demo/pipeline.py runs
them in order): each defines `demo_step(project, ctx, state) -> dict[str, float] | None`."""
