"""Filter known-harmless lines that native solver code writes to the process's stderr.

SCIP (through OR-Tools' GSCIP) prints two ``ERROR`` lines about event handlers on every solve
(``shared/notes/method.md``); they are not errors and alarm users. Command-line entry points
call :func:`filter_native_stderr` once: Python's ``sys.stderr`` keeps writing to the real
stderr directly, while file descriptor 2 (used by C/C++ code) goes through a pipe whose lines
are forwarded unless they match a known-harmless pattern. The library itself never calls this,
and it does nothing when ``sys.stderr`` has been replaced (pytest's ``capsys``, embedding).
"""

from __future__ import annotations

import os
import sys
import threading

#: Byte patterns of native stderr lines that are dropped.
HARMLESS = (
    b"SCIPcatchEvent does not support variable or row change events",
    b"gscip_event_handler.cc",
)
_installed = False


def filter_native_stderr() -> None:
    """Install the filter (idempotent; a no-op where fd 2 cannot be redirected)."""
    global _installed
    if _installed or sys.stderr is not sys.__stderr__:
        return  # already installed, or Python's stderr is redirected (tests, embedding): keep it
    try:
        real = os.dup(2)
        r, w = os.pipe()
        os.dup2(w, 2)
        os.close(w)
    except OSError:
        return
    _installed = True
    if sys.stderr is not None:
        sys.stderr.flush()
    sys.stderr = open(real, "w", buffering=1, encoding="utf-8", errors="replace")  # noqa: SIM115

    def pump() -> None:
        with os.fdopen(r, "rb", buffering=0) as src:
            for line in iter(src.readline, b""):
                if not any(p in line for p in HARMLESS):
                    os.write(real, line)

    threading.Thread(target=pump, name="native-stderr-filter", daemon=True).start()
