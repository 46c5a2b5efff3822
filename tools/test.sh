#!/usr/bin/env bash
# The whole test suite, from a fresh machine: sets up .venv, installs, runs pytest.
# The suite mostly waits on the wall clock (real-time flights, autopilot processes), so it runs in
# ARSQUAD_TEST_WORKERS pytest-xdist workers (default 4; 0: in one process), the tests that must
# share a worker grouped by tests/conftest.py (--dist loadgroup). Extra arguments go to pytest.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$ROOT"
WORKERS="${ARSQUAD_TEST_WORKERS:-4}"
if [ "$WORKERS" != 0 ]; then
    set -- -n "$WORKERS" --dist loadgroup "$@"
fi
exec python -m pytest -q "$@"
