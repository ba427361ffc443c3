"""Layer 5: jobs (stage orchestration, no Qt), the `headpose` CLI and the Qt GUI (app/gui only)."""
