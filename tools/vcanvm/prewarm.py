"""Fill the guest's numba cache on the host before tools/vcan-vm boots (``--prewarm``).

Inside the emulated VM numba compiles 15-20x slower than here (minutes for the daemon's
and the emulator's kernels). tools/vcan-vm runs the guest with ``NUMBA_CPU_NAME=generic``
(portable x86-64 code) and ``NUMBA_CACHE_DIR`` on a share, so kernels compiled here with
the same two settings are loaded from the cache there. Runs a short lockstep loopback of
the controller and the emulator, which compiles every kernel they use. Best effort: a
failure only costs time in the guest, so it warns and exits 0.
"""

from __future__ import annotations

import os
import sys
import time


def main() -> int:
    if os.environ.get("NUMBA_CPU_NAME") != "generic" or not os.environ.get("NUMBA_CACHE_DIR"):
        print("prewarm: run by tools/vcan-vm (needs NUMBA_CPU_NAME=generic and NUMBA_CACHE_DIR)",
              file=sys.stderr)
        return 2
    t = time.monotonic()
    try:
        from ehs_rt.harness.loopback import LoopbackOptions, run_loopback

        run_loopback(0.02, LoopbackOptions(mode="lockstep"))
    except Exception as exc:  # noqa: BLE001 - an optimisation must not fail the run
        print(f"tools/vcan-vm: warning: numba prewarm failed ({type(exc).__name__}: {exc}); "
              "the guest compiles instead", file=sys.stderr)
        return 0
    print(f"tools/vcan-vm: numba cache for the guest filled in {time.monotonic() - t:.1f} s",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
