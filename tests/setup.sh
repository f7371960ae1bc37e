#!/usr/bin/env sh
# Prepares what the test suite needs besides Rust: a Python virtual
# environment in .venv with the peers the tests compare against, a
# headless browser (Debian's `chromium`) that opens the pages and pictures
# the tools write, and Foxglove's client library for its protocol (npm's
# @foxglove/ws-protocol, in tests/node) that talks to `laser foxglove`.
set -eu
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r tests/python/requirements.txt
.venv/bin/python -c "import control; print('python-control', control.__version__, 'ready in .venv')"
# A headless browser for the pages, and a font for the PNG pictures' words.
need=""
command -v chromium >/dev/null 2>&1 || need="chromium"
find /usr/share/fonts -name '*.ttf' 2>/dev/null | grep -q . || need="$need fonts-dejavu-core"
if [ -n "$need" ]; then
    as_root=""
    [ "$(id -u)" = 0 ] || as_root="sudo"
    # Without them the browser tests say they were skipped, and why.
    { $as_root apt-get update -qq &&
        DEBIAN_FRONTEND=noninteractive $as_root apt-get install -y -q $need >/dev/null; } ||
        echo "setup: $need could not be installed: the browser checks will be skipped"
fi
command -v chromium >/dev/null 2>&1 && echo "chromium ready: $(command -v chromium)" || true
if command -v npm >/dev/null 2>&1; then
    (cd tests/node && npm ci --no-audit --no-fund --silent) ||
        echo "setup: npm could not install tests/node: the Foxglove client test will be skipped"
else
    echo "setup: no npm: the Foxglove client test will be skipped"
fi
