"""Atomic file writes: write a temporary file next to the target, then ``os.replace`` it.

A reader (or a run resumed after a crash) sees either the old file or the complete new one, never a
half-written one. The temporary file is ``<name><suffix>`` in the target's directory (same file
system, so the replace is atomic); a writer that fails leaves it behind, as before, and the next
write replaces it.
"""
from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path


def write_atomically(path: str | Path, write: Callable[[Path], object], suffix: str = ".tmp") -> Path:
    """Call ``write(tmp)`` for the temporary path, then move it onto ``path``; returns ``path``.

    ``suffix`` lets writers that insist on an extension keep it (``np.savez`` appends ``.npz``).
    """
    path = Path(path)
    tmp = path.with_name(path.name + suffix)
    write(tmp)
    os.replace(tmp, path)
    return path


def write_text_atomically(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically; returns ``path``."""
    return write_atomically(path, lambda tmp: tmp.write_text(text))
