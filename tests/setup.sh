#!/usr/bin/env sh
# Prepares what the test suite needs besides Rust: a Python virtual
# environment in .venv with the peers the tests compare against.
set -eu
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r tests/python/requirements.txt
.venv/bin/python -c "import control; print('python-control', control.__version__, 'ready in .venv')"
