"""The offline products of `sweeploc build-site`, as the online stages read them.

`SiteBuild` holds, for one site content hash:
- landmark_ids (K,), landmark_xy (K, 2): in the site's landmark order;
- transition_counts_cw (K, K): phi_ij of paper eq. 13 from simulated clockwise sweeps
  (row i = earlier landmark, column j = the next one);
- covisible (K, K) bool: some accessible cell sees both landmarks (the paper's "in
  line-of-sight of each other", eq. 27);
- grid_xy (C, 2): centres of accessible cells, grid_step_m apart;
- grid_likelihood (C, K) uint8: how likely a detector in cell c is to report landmark k, in
  1/255 (geometry.visibility.detection_likelihood: view angle, range, the share of the board
  in sight); grid_visible (C, K) bool: that likelihood is not 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np


def raster_neighbours(ij: np.ndarray, cells: int) -> np.ndarray:
    """(N, (2 cells + 1)^2): each raster point's index, then those of the points within
    `cells` steps of it (ij (N, 2) rows and columns); a position with none gives the point
    itself, so a maximum over the row is the neighbourhood's."""
    own = np.arange(len(ij))
    if not len(ij):
        return own[:, None]
    raster = np.full(tuple(ij.max(axis=0) + 1 + 2 * cells), -1, np.int64)
    raster[ij[:, 0] + cells, ij[:, 1] + cells] = own
    columns = [own]
    for di in range(-cells, cells + 1):
        for dj in range(-cells, cells + 1):
            if di or dj:
                other = raster[ij[:, 0] + cells + di, ij[:, 1] + cells + dj]
                columns.append(np.where(other >= 0, other, own))
    return np.stack(columns, axis=1)


def neighbourhood_max(values: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
    """(M, ...): the largest of values (N, ...) over each row of neighbours (M, S) of
    indices into it (as `raster_neighbours` gives)."""
    out = values[neighbours[:, 0]]
    for j in range(1, neighbours.shape[1]):
        np.maximum(out, values[neighbours[:, j]], out=out)
    return out


@dataclass(frozen=True)
class GridBlocks:
    """The accessible grid in square blocks of cells, for bounds that hold for a whole block."""

    order: np.ndarray  # (C,) the cells, block by block
    starts: np.ndarray  # (B,) where each block's cells begin in `order`
    neighbours: np.ndarray  # (B, S) each block and the blocks within `reach` (`raster_neighbours`)

    @classmethod
    def of(cls, ij: np.ndarray, size: int, reach: int) -> GridBlocks:
        block_ij = ij // size
        key = block_ij[:, 0] * (int(block_ij[:, 1].max(initial=0)) + 1) + block_ij[:, 1]
        order = np.argsort(key, kind="stable")
        first = np.flatnonzero(np.diff(key[order], prepend=-1) != 0)
        return cls(order, first, raster_neighbours(block_ij[order[first]], reach))

    def largest(self, table: np.ndarray) -> np.ndarray:
        """(B, K): the largest of table (C, K) over each block and the blocks around it."""
        most = np.maximum.reduceat(table[self.order], self.starts, axis=0)
        return neighbourhood_max(most, self.neighbours)

    def cells_of(self, blocks: np.ndarray) -> np.ndarray:
        """The cells of `blocks` (indices into the block list)."""
        ends = np.append(self.starts[1:], len(self.order))
        return np.concatenate([self.order[self.starts[b] : ends[b]] for b in blocks])


@dataclass
class SiteBuild:
    site: object
    site_hash: str
    landmark_ids: list[str]
    landmark_xy: np.ndarray
    transition_counts_cw: np.ndarray
    covisible: np.ndarray
    grid_xy: np.ndarray
    grid_visible: np.ndarray
    grid_step_m: float
    sweeps: int
    params: dict | None = None  # the build parameters (seed, grid step, ...) from build.json
    folder: Path | None = None  # where the build lives (None for an unsaved build)
    detectors: dict | None = None  # family -> detector_build.DetectorInfo of the built detectors
    grid_likelihood: np.ndarray | None = None  # (C, K) uint8; None: 1 wherever grid_visible

    def likelihood_table(self) -> np.ndarray:
        """(C, K) uint8 detection likelihoods in 1/255."""
        if self.grid_likelihood is not None:
            return self.grid_likelihood
        return np.where(np.asarray(self.grid_visible, bool), np.uint8(255), np.uint8(0))

    @cached_property
    def grid_raster_index(self) -> np.ndarray:
        """(C, 2) int: each cell's row and column in a raster of the grid's bounding box."""
        corner = self.grid_xy.min(axis=0)
        return np.rint((self.grid_xy - corner) / self.grid_step_m).astype(np.int64)

    def grid_neighbours(self, cells: int) -> np.ndarray:
        """(C, (2 cells + 1)^2) int: each cell's index, then those of the cells within `cells`
        steps of it (the cell itself where there is none); cached per `cells`."""
        cache = self.__dict__.setdefault("_neighbours", {})
        if cells not in cache:
            cache[cells] = raster_neighbours(self.grid_raster_index, cells)
        return cache[cells]

    def grid_blocks(self, size: int, reach: int = 1) -> GridBlocks:
        """The grid cut into size x size blocks of cells, each with the blocks within `reach`
        blocks of it (cached)."""
        cache = self.__dict__.setdefault("_blocks", {})
        if (size, reach) not in cache:
            cache[size, reach] = GridBlocks.of(self.grid_raster_index, size, reach)
        return cache[size, reach]

    def block_likelihood(self, size: int, reach: int = 1) -> np.ndarray:
        """(B, K) uint8: the largest detection likelihood over each of `grid_blocks(size,
        reach)` and the blocks around it (cached): a bound for all its cells at once."""
        cache = self.__dict__.setdefault("_block_likelihood", {})
        if (size, reach) not in cache:
            cache[size, reach] = self.grid_blocks(size, reach).largest(self.likelihood_table())
        return cache[size, reach]

    def digest(self) -> str:
        """What stages reading the build key their cache on: site content and build parameters."""
        import json

        return f"{self.site_hash}/{json.dumps(self.params or {}, sort_keys=True)}"

    def transitions(self, direction: str, smoothing: float = 0.0) -> np.ndarray:
        """Row-stochastic A[i, j] = P(next = j | current = i) for a 'cw' or 'ccw' sweep.

        A_CCW uses the transposed counts (paper eq. 14): a counter-clockwise sweep meets the
        same landmarks in reverse order. `smoothing` is added to every count before
        normalising, so a transition never seen in simulation stays possible.
        """
        if direction not in ("cw", "ccw"):
            raise ValueError(f"direction must be 'cw' or 'ccw', not {direction!r}")
        counts = self.transition_counts_cw if direction == "cw" else self.transition_counts_cw.T
        counts = counts.astype(float) + smoothing
        totals = counts.sum(axis=1, keepdims=True)
        k = counts.shape[0]
        return np.divide(counts, totals, out=np.full_like(counts, 1.0 / k), where=totals > 0)

    def index_of(self, landmark_id: str) -> int:
        return self.landmark_ids.index(landmark_id)

    def visible_near(self, x: float, y: float, radius_m: float) -> np.ndarray:
        """Bool (K,): landmarks visible from some accessible cell within radius_m of (x, y)."""
        near = np.hypot(self.grid_xy[:, 0] - x, self.grid_xy[:, 1] - y) <= radius_m
        if not near.any():
            nearest = np.argmin(np.hypot(self.grid_xy[:, 0] - x, self.grid_xy[:, 1] - y))
            near[nearest] = True
        return self.grid_visible[near].any(axis=0)
