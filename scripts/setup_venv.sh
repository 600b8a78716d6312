#!/usr/bin/env bash
# Create (or refresh) .venv/ at the repo root with every pinned dependency and the package itself.
# Idempotent: re-running with unchanged requirements.txt and setup.py installs nothing.
set -euo pipefail
cd "$(dirname "$0")/.."
python_bin=${PYTHON:-python3.11}
command -v "$python_bin" >/dev/null 2>&1 || python_bin=python3
if [ ! -x .venv/bin/python ]; then
  "$python_bin" -m venv .venv
  touch .venv/COLCON_IGNORE  # colcon must not crawl the venv when the repo sits in a workspace
fi
want=$(cat requirements.txt setup.py setup.cfg | sha256sum | cut -d' ' -f1)
if [ "$(cat .venv/.sparse_enhance_installed 2>/dev/null || true)" != "$want" ]; then
  echo 'setup_venv: installing pinned dependencies into .venv/ (about a minute on a fresh machine)'
  .venv/bin/python -m pip install -q --disable-pip-version-check -r requirements.txt
  .venv/bin/python -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
  echo "$want" > .venv/.sparse_enhance_installed
fi
