#!/usr/bin/env bash
# Regenerate docs/screenshots: every panel empty, filled (tracked tiny demo) and trained (a small trained
# fixture) at 1400x900 and 1024x700 through tests/test_screenshots.py, then, from a trained demo-size project,
# each panel as `headpose gui PROJECT --panel P --screenshot` draws it (demo-<panel>-1400x900.png).
#
#   bash scripts/screenshots.sh                 # uses ./demo-project when it holds trained runs
#   bash scripts/screenshots.sh --build         # first runs `headpose demo` (slow: minutes on 2 cores)
#   bash scripts/screenshots.sh --project DIR   # another trained demo-size project
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
PROJECT=demo-project
BUILD=0
while [ $# -gt 0 ]; do
    case "$1" in
        --build) BUILD=1 ;;
        --project) PROJECT="$2"; shift ;;
        *) echo "screenshots.sh: unknown option $1 (use --build or --project DIR)" >&2; exit 2 ;;
    esac
    shift
done
export QT_QPA_PLATFORM=offscreen PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
OUT=docs/screenshots
mkdir -p "$OUT"
HEADPOSE_SCREENSHOTS="$PWD/$OUT" "$PY" -m pytest -q -p no:cacheprovider tests/test_screenshots.py tests/test_capture_session.py
if [ "$BUILD" = 1 ]; then
    "$PY" -m app.cli demo --out "$PROJECT" --size demo
fi
if [ -f "$PROJECT/project.toml" ] && ls "$PROJECT"/models/runs/*/summary.json >/dev/null 2>&1; then
    for panel in Pipeline Calibration Tracking Reconstruction Corpus Training Review; do
        slug=$(echo "$panel" | tr '[:upper:]' '[:lower:]')
        "$PY" -m app.cli gui "$PROJECT" --panel "$panel" --screenshot "$OUT/demo-$slug-1400x900.png" --force
    done
    echo "demo screenshots from $PROJECT written to $OUT"
else
    echo "no trained project at $PROJECT: demo-*.png left as they are (run with --build to make one)" >&2
fi
