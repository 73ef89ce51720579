"""PyBullet imported once per process with its build banner silenced.

PyBullet's C extension prints ``pybullet build time: ...`` when it is first imported (on the process's
file descriptor 2, below Python's ``sys.stderr``). It tells a user nothing, so every cell module that uses
PyBullet imports it from here: :func:`import_pybullet` redirects file descriptors 1 and 2 to /dev/null
around the first import only (later imports are the cached module, nothing is redirected). This module
imports nothing else from the cell and nothing heavy, so importing it does not import PyBullet until a
module asks for it.
"""
from __future__ import annotations

import importlib
import os
import sys

__all__ = ["import_pybullet"]


def _flush_c_stdio() -> None:
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except Exception:  # pragma: no cover - no C library to flush
        pass


def import_pybullet():
    """The ``pybullet`` module; on the process's first import its banner goes to /dev/null."""
    mod = sys.modules.get("pybullet")
    if mod is not None:
        return mod
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # pragma: no cover - a closed stream
            pass
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:  # pragma: no cover - no descriptors to redirect (embedded interpreters)
        return importlib.import_module("pybullet")
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        mod = importlib.import_module("pybullet")
        _flush_c_stdio()          # a banner still in the C library's buffer goes to /dev/null too
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved + [devnull]:
            os.close(fd)
    return mod
