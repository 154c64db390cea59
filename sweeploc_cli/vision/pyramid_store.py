"""The decoded survey photos' pyramids, in memory or, for a survey too big for it, in a file.

The cnn's training draws every sample from a photo's pyramid, in random order, many times
over. Decoding each photo once keeps that cheap, but an airport's 7,440 photos decode to
about 20 GB (2.7 MB each as the classifier's and the locator's pyramids). Past a budget the
pyramids go to an unlinked temporary file instead, and each access reads its levels back
with one `pread` per level: from the page cache, which the kernel gives back under pressure,
so the process itself stays small and a machine with less memory only reads from disk more.
The pixels are the same either way, so training is too.

Written here because what is stored is a list of differently shaped uint8 arrays per photo,
read in random order: numpy's memmap would count every page read towards the process's
resident memory, and the dataset libraries that do this (webdataset, zarr) bring far more
than these forty lines.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator, Sequence

import numpy as np

# Decoded pyramids above this total go to a file (the food plaza's 825 photos take 2.2 GB).
MEMORY_BUDGET_BYTES = 4 * 2**30
# A pyramid's levels take 4/3 of its base (each level a quarter of the one before).
PYRAMID_FACTOR = 4 / 3


def decoded_bytes(width: int, height: int, work_width: int, reference_width: int) -> float:
    """Roughly what one photo's two pyramids take decoded (3 bytes a pixel)."""
    scale = min(1.0, reference_width / width)
    base = width * height * scale * scale
    work = work_width * height * work_width / width
    return 3 * PYRAMID_FACTOR * (base + work)


class PyramidFile(Sequence):
    """Append-only list of pyramids (lists of uint8 arrays) kept in an unlinked file."""

    def __init__(self, folder: str | None = None):
        self._file = tempfile.TemporaryFile(dir=folder)  # gone when closed or the process ends
        self._end = 0
        self._entries: list[list[tuple[int, tuple[int, ...]]]] = []

    def append(self, levels: list[np.ndarray]) -> None:
        entry = []
        for level in levels:
            data = np.ascontiguousarray(level, np.uint8)
            os.pwrite(self._file.fileno(), data.data, self._end)
            entry.append((self._end, data.shape))
            self._end += data.nbytes
        self._entries.append(entry)

    def __len__(self) -> int:
        return len(self._entries)

    def __getitem__(self, index):  # type: ignore[override]
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        levels = []
        for offset, shape in self._entries[index]:
            level = np.empty(shape, np.uint8)
            if os.preadv(self._file.fileno(), [level], offset) != level.nbytes:
                raise OSError(f"the pyramid file is shorter than written ({offset})")
            levels.append(level)
        return levels

    def __iter__(self) -> Iterator[list[np.ndarray]]:
        return (self[i] for i in range(len(self)))

    def close(self) -> None:
        self._file.close()
