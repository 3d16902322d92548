# Sourced by tools/demo and tools/test: create or reuse .venv and install ehs-rt into it.
# Re-installs only when pyproject.toml changed since the last install. Each set-up phase
# is one line on stderr ("ehs-rt: installing ... done (41 s)"); what venv, pip and the
# build print (progress, notices, warnings about the machine's pip configuration) goes
# to the log file the lines name, and is shown only when a phase fails.
set -euo pipefail
EHS_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
EHS_VENV="${EHS_VENV:-$EHS_ROOT/.venv}"
PYTHON="${PYTHON:-python3}"
EHS_SETUP_LOG="$EHS_VENV/ehs-rt-setup.log"

# ehs_phase WHAT CMD [ARG...]: print "ehs-rt: WHAT ... ", run CMD with its output into the
# log, end the line with "done (N s)"; on failure the end of the log and CMD's exit code
ehs_phase() {
    local what="$1" t0=$SECONDS rc=0
    shift
    printf 'ehs-rt: %s ... ' "$what" >&2
    echo "== $(date '+%F %T') $what: $*" >>"$EHS_SETUP_LOG"
    "$@" >>"$EHS_SETUP_LOG" 2>&1 </dev/null || rc=$?
    if [ "$rc" = 0 ]; then
        printf 'done (%d s)\n' $((SECONDS - t0)) >&2
        return 0
    fi
    printf 'FAILED (exit %d); the end of %s:\n' "$rc" "$EHS_SETUP_LOG" >&2
    tail -n 30 "$EHS_SETUP_LOG" >&2
    exit "$rc"
}

stamp="$EHS_VENV/.ehs-rt-installed"
if [ ! -x "$EHS_VENV/bin/python" ] || [ ! -f "$stamp" ] || [ "$EHS_ROOT/pyproject.toml" -nt "$stamp" ]; then
    mkdir -p "$EHS_VENV"
    echo "ehs-rt: setting up $EHS_VENV (once; the log: $EHS_SETUP_LOG)" >&2
    if [ ! -x "$EHS_VENV/bin/python" ]; then
        ehs_phase "creating the virtual environment ($("$PYTHON" --version 2>&1))" \
            "$PYTHON" -m venv "$EHS_VENV"
    fi
    # quiet pip: no version nag, no progress bars; its warnings stay in the log
    export PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_INPUT=1 PIP_PROGRESS_BAR=off
    ehs_phase "updating pip" "$EHS_VENV/bin/python" -m pip install --upgrade pip
    ehs_phase "installing ehs-rt and its dependencies (numpy, numba, python-can, cantools, matplotlib, pytest, ...)" \
        "$EHS_VENV/bin/python" -m pip install -e "$EHS_ROOT[test]"
    # numba compiles the controller's, the plant's and the statistics' kernels on their
    # first call and caches them: do it here, so the first run starts at once
    ehs_phase "compiling the numba kernels (cached for later runs)" \
        "$EHS_VENV/bin/python" -m ehs_rt demo --lockstep --duration 0.2
    touch "$stamp"
fi
export PATH="$EHS_VENV/bin:$PATH"
cd "$EHS_ROOT"
