#!/usr/bin/env bash
# The whole test suite, from a fresh machine: sets up .venv, installs, runs pytest.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$ROOT"
exec python -m pytest -q "$@"
