#!/usr/bin/env bash
# Make or reuse the local virtual environment .venv and install the workstation (with the test extras and the
# optional generic face landmarks, so their tests run too).
# torch is installed first at the CPU build that lies on this machine's disk (2.13.0), so the
# project's torch range is already satisfied and pip never pulls a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
stamp=.venv/.installed-$(cat pyproject.toml scripts/bootstrap.sh | sha1sum | cut -c1-12)
if [ ! -f "$stamp" ]; then
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -c "import torch" 2>/dev/null || .venv/bin/python -m pip install -q "torch==2.13.0"
  .venv/bin/python -m pip install -q -e ".[test,landmarks,text]"
  rm -f .venv/.installed-*
  touch "$stamp"
fi
# The study's browser test drives Debian's chromium through chromium-driver; install them when missing and apt
# exists (a machine without them skips that test cleanly).
if ! command -v chromium >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo -n"
  { $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium chromium-driver; } \
    >/dev/null 2>&1 || echo "bootstrap: could not install chromium (the browser test will be skipped)" >&2
fi
