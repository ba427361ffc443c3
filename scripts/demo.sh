#!/usr/bin/env bash
# Install (or reuse .venv) and run the main job: the synthetic demo project through every stage.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
exec .venv/bin/headpose demo "$@"
