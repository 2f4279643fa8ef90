"""Silence what C code prints on the process's stdout and stderr (PyBullet's banners).

No pybullet import here: ``agents`` uses :func:`quiet_native_output` before the
simulator is loaded.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def quiet_native_output() -> Iterator[None]:
    """Silence what C code writes on file descriptors 1 and 2 inside the block.

    PyBullet prints a build banner on stderr when imported and ``argv[0]=`` on
    stdout when it connects; neither belongs in a user's output. Keep the block
    to the native call: anything else printed inside it is lost too.
    """
    # C code writes to the descriptors 1 and 2 whatever sys.stdout is (pytest, Jupyter
    # replace it), so those are what is redirected.
    fds = (1, 2)
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(AttributeError, OSError, ValueError):
            stream.flush()
    try:
        libc = ctypes.CDLL(None)
        saved = [os.dup(fd) for fd in fds]
    except (OSError, TypeError):  # no C library (TypeError on Windows), or no descriptors
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    for fd in fds:
        os.dup2(devnull, fd)
    try:
        yield
    finally:
        libc.fflush(None)
        for fd, old in zip(fds, saved, strict=True):
            os.dup2(old, fd)
            os.close(old)
        os.close(devnull)
