"""Worker processes that die with their parent: a SIGKILLed ``train`` or ``collect`` leaves no headless writer.

Linux only (``prctl(PR_SET_PDEATHSIG)``, the kernel sends the signal when the parent exits); elsewhere
nothing changes. Imports nothing heavy, so spawned workers can call it first thing.
"""
from __future__ import annotations

import os
import signal
import sys

PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent(parent_pid: int, sig: int = signal.SIGKILL) -> bool:
    """Have the kernel send ``sig`` (SIGKILL) to this process when its parent ``parent_pid`` dies; exit at
    once (status 1) where that parent is already gone. Returns whether the death signal is set (False
    off Linux or without prctl). The checkpoints and dataset shards are written to survive a kill."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        ok = libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)
    return ok
