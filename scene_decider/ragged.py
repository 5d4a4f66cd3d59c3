"""Ragged arrays as flat rows plus pointers: the index arithmetic every collation step shares.

A ragged array of S segments is ``rows`` [N, ...] with ``ptr`` [S + 1] (segment i is
``rows[ptr[i]:ptr[i+1]]``), or equivalently per-segment ``counts`` [S] (``ptr = ptr_from_counts(counts)``).
All functions are vectorized numpy (no Python loop per segment).
"""
from __future__ import annotations

import numpy as np


def ptr_from_counts(counts: np.ndarray) -> np.ndarray:
    """Segment pointers [S + 1] (int64, starting at 0) of segments with ``counts`` [S] rows."""
    counts = np.asarray(counts, np.int64)
    ptr = np.zeros(len(counts) + 1, np.int64)
    np.cumsum(counts, out=ptr[1:])
    return ptr


def starts_from_counts(counts: np.ndarray) -> np.ndarray:
    """First row [S] of every segment (``ptr_from_counts(counts)[:-1]``)."""
    return ptr_from_counts(counts)[:-1]


def segment_ids(counts: np.ndarray) -> np.ndarray:
    """Segment number of every row: [0]*c0 + [1]*c1 + ... (int64 [sum(counts)])."""
    counts = np.asarray(counts, np.int64)
    return np.repeat(np.arange(len(counts), dtype=np.int64), counts)


def local_index(counts: np.ndarray) -> np.ndarray:
    """Position of every row inside its segment: 0..c0-1, 0..c1-1, ... (int64 [sum(counts)])."""
    counts = np.asarray(counts, np.int64)
    total = int(counts.sum())
    return np.arange(total, dtype=np.int64) - np.repeat(starts_from_counts(counts), counts)


def gather_rows(ptr: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row numbers of the segments ``idx`` (any order, repeats allowed) concatenated, and their counts.

    ``rows[gather_rows(ptr, idx)[0]]`` is the ragged array of the selected segments.
    """
    idx = np.asarray(idx, np.int64)
    start, counts = ptr[idx], ptr[idx + 1] - ptr[idx]
    offsets = np.repeat(start - starts_from_counts(counts), counts)
    return np.arange(int(counts.sum()), dtype=np.int64) + offsets, counts


def gather(rows: np.ndarray, ptr: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows of the segments ``idx`` concatenated, and the segment lengths."""
    take, counts = gather_rows(ptr, idx)
    return rows[take], counts


def group_ptr(counts: np.ndarray, group_size: int) -> np.ndarray:
    """Pointers [G + 1] of consecutive groups of ``group_size`` segments (rows per group summed)."""
    counts = np.asarray(counts, np.int64)
    per_group = np.add.reduceat(counts, np.arange(0, len(counts), group_size)) if len(counts) else counts
    return ptr_from_counts(per_group)
