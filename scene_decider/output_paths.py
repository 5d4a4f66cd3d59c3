"""Paths a run will write (an output file, a log or bag directory), checked before the run starts.

ROS-free: used by ``closed_loop`` for its options and by ``sumo_bridge`` for its ``metrics_file``
parameter, so that a bad path is one clear line up front, not a traceback after a run of hours.
"""
from __future__ import annotations

import os
from pathlib import Path


def path_problem(path: Path, what: str) -> str | None:
    """Why ``path`` cannot become a ``what`` ('directory' or 'file') this run writes; None when it can.

    Checked before anything starts: an existing path of the other kind, or a nearest existing
    ancestor that is not a writable directory.
    """
    if path.exists():
        if what == "directory" and not path.is_dir():
            return "exists and is not a directory"
        if what == "file" and path.is_dir():
            return "is a directory"
        return None if os.access(path if what == "directory" else path.parent, os.W_OK) else "is not writable"
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        return f"cannot be created: {parent} is not a directory"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"cannot be created: {parent} is not writable"
    return None
