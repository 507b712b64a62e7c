"""``import pybullet`` without its "pybullet build time" banner (printed by the C extension, so
``contextlib.redirect_stdout`` cannot catch it: file descriptors 1 and 2 are redirected instead)."""
from __future__ import annotations

import ctypes
import os
import sys


def _quiet_import():
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in saved:
            os.dup2(devnull, fd)
        import pybullet

        ctypes.CDLL(None).fflush(None)  # in case the banner sits in C's stdio buffer
    finally:
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)
    return pybullet


pb = _quiet_import()
