# Sourced by tools/demo and tools/test: create or reuse .venv and install ehs-rt into it.
# Re-installs only when pyproject.toml changed since the last install.
set -euo pipefail
EHS_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
EHS_VENV="${EHS_VENV:-$EHS_ROOT/.venv}"
PYTHON="${PYTHON:-python3}"
if [ ! -x "$EHS_VENV/bin/python" ]; then
    echo "ehs-rt: creating virtual environment $EHS_VENV" >&2
    "$PYTHON" -m venv "$EHS_VENV"
fi
stamp="$EHS_VENV/.ehs-rt-installed"
if [ ! -f "$stamp" ] || [ "$EHS_ROOT/pyproject.toml" -nt "$stamp" ]; then
    echo "ehs-rt: installing ehs-rt and its dependencies into $EHS_VENV" >&2
    "$EHS_VENV/bin/python" -m pip install -q --upgrade pip >&2
    "$EHS_VENV/bin/python" -m pip install -q -e "$EHS_ROOT[test]" >&2
    touch "$stamp"
fi
export PATH="$EHS_VENV/bin:$PATH"
cd "$EHS_ROOT"
