#!/usr/bin/env bash
# The whole test suite, from a fresh machine: sets up .venv, installs, runs pytest.
# One process by default: ARSQUAD_TEST_WORKERS=4 runs it in pytest-xdist workers (the tests that
# must share a worker grouped by tests/conftest.py, --dist loadgroup), about 13 minutes instead of
# 20 here, but real-PX4 flights still fail there now and then (tests/README.md). Extra arguments
# go to pytest.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$ROOT"
WORKERS="${ARSQUAD_TEST_WORKERS:-0}"
if [ "$WORKERS" != 0 ]; then
    set -- -n "$WORKERS" --dist loadgroup "$@"
fi
exec python -m pytest -q "$@"
