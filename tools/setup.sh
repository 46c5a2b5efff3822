# Sourced by tools/demo.sh and tools/test.sh: make .venv (Python >= 3.11) and install arsquad
# with its test extras into it, once per change of pyproject.toml.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
PYTHON="${PYTHON:-python3}"
if ! "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
    echo "arsquad needs Python 3.11 or newer ($PYTHON is $("$PYTHON" --version 2>&1))" >&2
    exit 1
fi
if [ ! -x "$VENV/bin/python" ]; then
    "$PYTHON" -m venv "$VENV"
fi
STAMP="$VENV/.arsquad-installed"
WANT="$(cat "$ROOT/pyproject.toml" | sha256sum | cut -d' ' -f1)"
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$WANT" ]; then
    echo "setting up $VENV (log: $VENV/install.log) ..." >&2
    {
        "$VENV/bin/python" -m pip install --upgrade pip &&
        "$VENV/bin/python" -m pip install "torch==2.13.0" &&  # first: its CPU wheel, not a CUDA build via sb3
        "$VENV/bin/python" -m pip install -e "$ROOT[dev,baselines,ray]"
    } > "$VENV/install.log" 2>&1 || { tail -n 30 "$VENV/install.log" >&2; exit 1; }
    "$VENV/bin/rerun" analytics disable >/dev/null 2>&1 || true
    echo "$WANT" > "$STAMP"
fi
# compile the numba kernels into their on-disk cache once (again when sources, numba or CPU change)
"$VENV/bin/python" -m arsquad.warmup --check >/dev/null 2>&1 || "$VENV/bin/python" -m arsquad.warmup
export PATH="$VENV/bin:$PATH"
export MAVLINK20=1
