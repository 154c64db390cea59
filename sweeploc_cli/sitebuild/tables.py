"""`sweeploc build-site`: compute, save and find the offline products of a site.

Products are cached by content: the key is the site's content hash (site.json and every logo
image it references) plus the build parameters and BUILD_VERSION, so editing the site or
changing a parameter makes `locate` ask for a rebuild instead of using stale tables.
"""

from __future__ import annotations

import contextlib
import glob
import hashlib
import logging
import os
import tempfile
import time
from contextlib import AbstractContextManager
from pathlib import Path

import numpy as np
import shapely

from sweeploc_cli import __version__
from sweeploc_cli.core.files import write_npz_atomic
from sweeploc_cli.core.lock import exclusive_lock
from sweeploc_cli.core.store import Fill, ProductKind, ProductStore, remove_staging_leftovers
from sweeploc_cli.errors import InputError
from sweeploc_cli.models.site import Site, site_json_path
from sweeploc_cli.models.site_build import SiteBuild

log = logging.getLogger(__name__)

SCHEMA = "sweeploc.site_build"
SCHEMA_VERSION = 1
# Bump when the products change for the same site and parameters. 3: the visibility table
# holds detection likelihoods (geometry.visibility.detection_likelihood), not a hard cut-off
# at 50 m and 80 degrees, and the simulated sweeps draw what they see from them (issue 17).
BUILD_VERSION = 3
DEFAULT_SWEEPS = 16_000  # N_s of the paper (Table 4)
DEFAULT_GRID_STEP_M = 0.5
DEFAULT_SEED = 0
MANIFEST = "build.json"
SITE_BUILDS = ProductStore(
    ProductKind(SCHEMA, SCHEMA_VERSION, MANIFEST, "run `sweeploc build-site` again")
)
# How long a second writer of a build waits for the first before giving up (the food plaza
# with both detectors builds in about 15 min on 2 cores).
BUILD_LOCK_WAIT_S = 3600.0


def site_content_hash(site: Site) -> str:
    """sha256 over site.json and the logo images it references."""
    digest = hashlib.sha256(site_json_path(site.folder).read_bytes())
    for lm in site.landmarks:
        if lm.logo is not None and lm.logo.path is not None:
            digest.update(lm.id.encode())
            digest.update(Path(lm.logo.path).read_bytes())
    return digest.hexdigest()


def build_params(sweeps: int, grid_step_m: float, seed: int) -> dict:
    return {
        "build_version": BUILD_VERSION,
        "sweeps": int(sweeps),
        "grid_step_m": float(grid_step_m),
        "seed": int(seed),
    }


def accessible_grid(site: Site, step_m: float) -> np.ndarray:
    """(C, 2) centres of the step_m cells whose centre is accessible."""
    minx, miny, maxx, maxy = site.accessible_area.bounds
    xs = np.arange(minx + step_m / 2, maxx, step_m)
    ys = np.arange(miny + step_m / 2, maxy, step_m)
    gx, gy = np.meshgrid(xs, ys)
    points = np.stack([gx.ravel(), gy.ravel()], axis=1)
    return points[shapely.contains_xy(site.accessible_area, points[:, 0], points[:, 1])]


def compute_site_build(
    site: Site,
    sweeps: int = DEFAULT_SWEEPS,
    grid_step_m: float = DEFAULT_GRID_STEP_M,
    seed: int = DEFAULT_SEED,
    progress=None,
) -> SiteBuild:
    """Simulate the sweeps for the HMM transitions and tabulate visibility on a grid.

    progress(step_name, done, total) is called as work completes.
    """
    from sweeploc_cli.models.hmm import simulate_sweep_counts

    geometry = site.geometry
    grid = accessible_grid(site, grid_step_m)
    if not len(grid):
        raise InputError(f"{site.name}: no accessible cell of {grid_step_m} m")
    report = _reporter(progress, "visibility grid", len(grid))
    likelihood = quantize_likelihood(geometry.detection_likelihood(grid, progress=report))
    visible = likelihood > 0
    covisible = covisibility(visible)
    rng = np.random.default_rng(seed)
    report = _reporter(progress, "simulated sweeps", sweeps)
    counts = simulate_sweep_counts(geometry, sweeps, rng, progress=report)
    return SiteBuild(
        site=site,
        site_hash=site_content_hash(site),
        landmark_ids=[lm.id for lm in site.landmarks],
        landmark_xy=geometry.landmark_xy.copy(),
        transition_counts_cw=np.asarray(counts, np.int64),
        covisible=covisible,
        grid_xy=grid,
        grid_visible=visible,
        grid_step_m=float(grid_step_m),
        sweeps=int(sweeps),
        params=build_params(sweeps, grid_step_m, seed),
        grid_likelihood=likelihood,
    )


def quantize_likelihood(likelihood: np.ndarray) -> np.ndarray:
    """(C, K) uint8 in 1/255 steps, rounded up so that no board that can be seen reads 0."""
    return np.ceil(np.clip(likelihood, 0.0, 1.0) * 255 - 1e-6).astype(np.uint8)


def covisibility(visible: np.ndarray, rows_per_block: int = 65_536) -> np.ndarray:
    """(K, K) bool: two landmarks are "in line of sight of each other" (eq. 27) when some
    cell sees both. A float32 product (BLAS) over blocks of cells: numpy multiplies integer
    matrices with a plain loop, which took over 15 minutes for the airport's 400,000 cells
    by 496 landmarks, and a block bounds the copy to a few hundred MB."""
    k = visible.shape[1]
    together = np.zeros((k, k), np.float32)
    for start in range(0, len(visible), rows_per_block):
        block = visible[start : start + rows_per_block].astype(np.float32)
        together += block.T @ block  # counts of at most 65,536 per block: exact in float32
    return together > 0


def _reporter(progress, name: str, total: int):
    if progress is None:
        return None
    state = {"done": 0}

    def advance(k: int) -> None:
        state["done"] += k
        progress(name, state["done"], total)

    progress(name, 0, total)
    return advance


# -- where builds live -----------------------------------------------------------------------


def default_build_dirs(site: Site) -> list[Path]:
    """SITE/build first; a per-user cache folder for sites in read-only or installed places.

    A bundled site pack installed with the package (under site-packages) builds into the
    cache first: an install folder is no place for 100 MB of products.
    """
    cache_root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    folder = Path(site.folder).resolve()
    # Named by the site's folder, so two sites that share a name never share a build.
    where = hashlib.sha256(str(folder).encode()).hexdigest()[:8]
    own, cached = folder / "build", cache_root / "sweeploc" / "sites" / f"{site.name}-{where}"
    installed = bool({"site-packages", "dist-packages"} & set(folder.parts))
    return [cached, own] if installed else [own, cached]


def site_build_fields(build: SiteBuild, params: dict, elapsed_s: float) -> Fill:
    """fill(folder) for the store: the tables' NPZ files, then the manifest's fields."""

    def fill(folder: Path) -> dict:
        write_npz_atomic(folder / "transitions.npz", {"counts_cw": build.transition_counts_cw})
        write_npz_atomic(
            folder / "visibility.npz",
            {
                "grid_xy": build.grid_xy,
                "grid_likelihood": build.likelihood_table(),
                "covisible": build.covisible,
            },
        )
        return {
            "generator": f"sweeploc {__version__} build-site",
            "site": build.site.name,
            "site_hash": build.site_hash,
            "params": params,
            "landmark_ids": build.landmark_ids,
            "grid_cells": int(len(build.grid_xy)),
            "elapsed_s": round(elapsed_s, 2),
        }

    return fill


def find_site_build(site: Site, folders: list[Path] | None = None) -> tuple[Path | None, str]:
    """(folder, "") of a current build, or (None, why not) when there is none."""
    site_hash = site_content_hash(site)
    why = f"site {site.name} has not been built; run `sweeploc build-site {site.folder}`"
    for folder in folders or default_build_dirs(site):
        manifest = _read_manifest(folder)
        if manifest is None:
            continue
        if manifest.get("site_hash") != site_hash:
            why = (
                f"site {site.name} changed since it was built; "
                f"run `sweeploc build-site {site.folder}` again"
            )
            continue
        if manifest.get("params", {}).get("build_version") != BUILD_VERSION:
            why = f"the build of site {site.name} is from an older sweeploc; rebuild it"
            continue
        return folder, ""
    return None, why


def _read_manifest(folder: Path) -> dict | None:
    return SITE_BUILDS.read_manifest(folder)


def load_site_build(site: Site, folders: list[Path] | None = None) -> SiteBuild:
    """The current build of `site`, or an InputError saying how to make one."""
    folder, why = find_site_build(site, folders)
    if folder is None:
        raise InputError(why)
    from sweeploc_cli.sitebuild.detectors import built_detectors

    manifest = _read_manifest(folder)
    try:
        with np.load(folder / "transitions.npz", allow_pickle=False) as t:
            counts = t["counts_cw"]
        with np.load(folder / "visibility.npz", allow_pickle=False) as v:
            grid_xy, likelihood, covisible = v["grid_xy"], v["grid_likelihood"], v["covisible"]
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(f"site build in {folder} is damaged ({exc}); rebuild it") from None
    if manifest["landmark_ids"] != [lm.id for lm in site.landmarks]:
        raise InputError(f"site build in {folder} does not match the site; rebuild it")
    return SiteBuild(
        site=site,
        site_hash=manifest["site_hash"],
        landmark_ids=list(manifest["landmark_ids"]),
        landmark_xy=site.geometry.landmark_xy.copy(),
        transition_counts_cw=counts,
        covisible=covisible,
        grid_xy=grid_xy,
        grid_visible=likelihood > 0,
        grid_likelihood=likelihood,
        grid_step_m=float(manifest["params"]["grid_step_m"]),
        sweeps=int(manifest["params"]["sweeps"]),
        params=dict(manifest["params"]),
        folder=folder,
        detectors=built_detectors(folder, manifest["site_hash"]),
    )


def build_site(
    site: Site,
    out: Path | None = None,
    sweeps: int = DEFAULT_SWEEPS,
    grid_step_m: float = DEFAULT_GRID_STEP_M,
    seed: int = DEFAULT_SEED,
    force: bool = False,
    progress=None,
) -> tuple[Path, bool]:
    """Build (or reuse) the site's products; returns (folder, reused).

    Holds the build lock throughout (see `build_lock`): a second build of the same site waits.
    """
    params = build_params(sweeps, grid_step_m, seed)
    folders = [Path(out)] if out is not None else default_build_dirs(site)
    try:
        target = _writable_folder(folders)
    except InputError:  # nowhere to write: a current build there is still good
        current = None if force else _current_build(site, folders, params)
        if current is None:
            raise
        return current, True
    with build_lock(site, target):
        remove_build_leftovers(target)
        current = None if force else _current_build(site, folders, params)
        if current is not None:
            return current, True
        started = time.perf_counter()
        build = compute_site_build(site, sweeps, grid_step_m, seed, progress)
        fill = site_build_fields(build, params, time.perf_counter() - started)
        SITE_BUILDS.write(target, fill, carry=_keep_vision_products)
    return target, False


def _current_build(site: Site, folders: list[Path], params: dict) -> Path | None:
    folder, _ = find_site_build(site, folders)
    manifest = None if folder is None else _read_manifest(folder)
    return folder if manifest is not None and manifest.get("params") == params else None


def build_lock(
    site: Site, folder: Path | None = None, wait_s: float | None = None
) -> AbstractContextManager[None]:
    """The lock that every writer of a site build holds: `.NAME.lock` beside the build folder
    (SITE/.build.lock), so two builds of one site never interleave their renames.

    folder: the build folder (default where build_site writes: the first writable place of
    default_build_dirs). Reentrant in one thread; a second process waits up to `wait_s`
    (default BUILD_LOCK_WAIT_S) with a warning naming the first, then fails.
    """
    if folder is None:
        try:
            folder = _writable_folder(default_build_dirs(site))
        except InputError:  # nothing can be written: nothing to guard
            return contextlib.nullcontext()
    folder = Path(folder)
    return exclusive_lock(
        folder.parent / f".{folder.name}.lock",
        f"build-site of {site.name}",
        BUILD_LOCK_WAIT_S if wait_s is None else wait_s,
    )


def remove_build_leftovers(folder: Path) -> None:
    """Clean up after builds that were killed, in and beside `folder` (build lock held).

    What a killed build had moved into its staging folder is put back first: the whole
    previous build when it was killed between publishing's two renames, else the survey and
    detectors it was carrying over (they are keyed by their own content, so any build of the
    site may hold them). Then every staging folder is removed.
    """
    folder = Path(folder)
    name = glob.escape(folder.name)
    leftovers = sorted(folder.parent.glob(f".partial-{name}-*"))
    for leftover in leftovers if not folder.exists() else []:
        previous = leftover / folder.name  # where core.store.publish moves the old build
        if _read_manifest(previous) is not None:
            os.replace(previous, folder)
            log.info("restored the build that an interrupted rebuild had moved away")
            break
    for leftover in leftovers if folder.is_dir() else []:
        for source in (leftover, leftover / folder.name):
            for item in [source / "detectors", *source.glob("survey-*")]:
                if item.is_dir() and not (folder / item.name).exists():
                    os.replace(item, folder / item.name)
    removed = [
        *remove_staging_leftovers(folder.parent, folder.name),
        *remove_staging_leftovers(folder),
        *remove_staging_leftovers(folder / "detectors"),
    ]
    if removed:
        log.info("removed what interrupted builds left: %s", ", ".join(map(str, removed)))


def _keep_vision_products(old: Path, new: Path) -> None:
    """Carry the survey and detectors over: they are keyed by their own content hashes."""
    for item in [old / "detectors", *old.glob("survey-*")]:
        if item.is_dir():
            os.replace(item, new / item.name)


def _writable_folder(folders: list[Path]) -> Path:
    for folder in folders:
        try:
            folder.parent.mkdir(parents=True, exist_ok=True)
            probe = tempfile.NamedTemporaryFile(dir=folder.parent, prefix=".write-test-")
            probe.close()
            return folder
        except OSError:
            log.info("cannot write a build under %s; trying the next place", folder.parent)
    raise InputError(f"cannot write the site build to any of: {', '.join(map(str, folders))}")
