"""Each pipeline stage as a job over a project; the one place that orchestrates (used by CLI and GUI)."""
