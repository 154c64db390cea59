"""Run every query of a data set through every variant, in a pool of processes (local, or a
Dask cluster's workers: core/executors.py), resumably.

Each query has its own run folder (`REPORT/runs/QID/`) holding the stage artifacts of all its
variants, so variants that share stages (the same detect, track and identify) compute them
once, and a rerun after an interruption only computes what is missing. The per-query rows go
to `REPORT/queries/QID.json` as each query finishes.
"""

from __future__ import annotations

import logging
import traceback
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from sweeploc_cli.core.context import StageContext
from sweeploc_cli.core.executors import dask_pool, init_worker, local_pool
from sweeploc_cli.core.files import write_json_atomic
from sweeploc_cli.core.selection import Selection
from sweeploc_cli.errors import SweepLocError
from sweeploc_cli.evaluate.dataset_reader import DatasetQuery
from sweeploc_cli.evaluate.metrics import (
    identification_accuracy,
    keyframe_precision_recall,
    mahalanobis2,
    position_error_m,
)
from sweeploc_cli.paths import safe_file_name

if TYPE_CHECKING:
    from sweeploc_cli.level_choice import MultiLevelSite
    from sweeploc_cli.site_runtime import Location, Site

log = logging.getLogger(__name__)


@dataclass
class EvalPlan:
    """What to run: the site, and per variant name its resolved stage selection."""

    site: Path
    selections: dict[str, Selection]  # variant name -> its stages
    report_dir: Path
    plot_queries: bool = False
    threads_per_job: int = 1
    extra: dict = field(default_factory=dict)

    def runs_dir(self) -> Path:
        return self.report_dir / "runs"

    def rows_path(self, query_id: str) -> Path:
        folder = self.report_dir / "queries"
        folder.mkdir(parents=True, exist_ok=True)
        return folder / f"{safe_file_name(query_id)}.json"

    def run_folder(self, query_id: str) -> Path:
        return self.runs_dir() / safe_file_name(query_id)


_OPEN_SITES: dict[tuple, Site] = {}  # per process: the open site, keyed by its files' stamps


def evaluate(
    plan: EvalPlan,
    queries: list[DatasetQuery],
    jobs: int,
    progress=None,
    scheduler: str | None = None,
    shared: list[Path] | None = None,
) -> dict:
    """{query id: {variant: row}} for the usable queries; progress(query_id, rows) per query.

    jobs 1 runs in this process; more uses a pool of fresh ("spawn") processes, each with
    `plan.threads_per_job` threads for OpenCV and onnxruntime. scheduler: the address of a
    Dask scheduler whose workers run the queries instead (core/executors.py); `shared`
    are the folders they must see.
    """
    results: dict[str, dict] = {}
    _OPEN_SITES.clear()  # one evaluation's worth: a site rebuilt since the last one is reloaded
    if scheduler is None and (jobs <= 1 or len(queries) <= 1):
        init_worker(plan.threads_per_job)
        for query in queries:
            results[query.id] = evaluate_query(plan, query)
            _tell(progress, query.id, results[query.id])
        return results
    if scheduler is not None:
        pool = dask_pool(scheduler, plan.threads_per_job, [*(shared or []), plan.report_dir])
    else:
        pool = local_pool(jobs, plan.threads_per_job)
    with pool as executor:
        pending = {executor.submit(evaluate_query, plan, q): q for q in queries}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                query = pending.pop(future)
                results[query.id] = future.result()
                _tell(progress, query.id, results[query.id])
    return results


def _tell(progress, query_id: str, rows: dict) -> None:
    if progress is not None:
        progress(query_id, rows)


def open_site_once(path: Path) -> Site | MultiLevelSite:
    """The worker's open Site for `path`: loaded (with its detectors) for the first query only,
    and again when its site.json or build changed (a Dask worker outlives one eval)."""
    from sweeploc_cli.level_choice import open_any_site

    folder = Path(path).resolve()
    files = ("site.json", "build/build.json", "levels/*/site.json", "levels/*/build/build.json")
    key = (folder, *(_stamp(p) for pattern in files for p in sorted(folder.glob(pattern))))
    if key not in _OPEN_SITES:
        _OPEN_SITES.clear()  # one site per worker at a time: its detectors are big
        _OPEN_SITES[key] = open_any_site(folder)
    return _OPEN_SITES[key]


def _stamp(path: Path) -> tuple[int, int] | None:
    try:
        status = path.stat()
    except OSError:
        return None
    return status.st_mtime_ns, status.st_size


def evaluate_query(plan: EvalPlan, query: DatasetQuery) -> dict:
    """{variant: row} for one query; a problem becomes the rows' `error`, never an exception."""
    from sweeploc_cli.level_choice import MultiLevelSite

    try:
        site = open_site_once(plan.site)
        if isinstance(site, MultiLevelSite):
            return _evaluate_on_levels(plan, site, query)
        ctx = site.open_query(query.video, query.compass)
    except SweepLocError as exc:
        return _all_failed(plan, query, str(exc))
    except Exception as exc:  # a broken file that a reader did not foresee: report, go on
        log.debug("query %s: %s", query.id, traceback.format_exc())
        return _all_failed(plan, query, f"{type(exc).__name__}: {exc}")
    scale = 1.0
    if query.truth.image_width_px and ctx.video is not None:
        scale = ctx.video.info.width / query.truth.image_width_px
    rows = {
        name: _run_variant(plan, site, ctx, query, name, sel, scale)
        for name, sel in plan.selections.items()
    }
    write_json_atomic(plan.rows_path(query.id), {"query": query.id, "variants": rows})
    return rows


def _evaluate_on_levels(plan: EvalPlan, site: MultiLevelSite, query: DatasetQuery) -> dict:
    """evaluate_query on a site with several levels: each variant runs on every level, the
    best level is kept (level_choice.py) and the row says whether it is the query's."""
    from sweeploc_cli.core.workspace import Workspace
    from sweeploc_cli.level_choice import choose_level, with_level

    contexts = {
        level_id: site.level(level_id).open_query(query.video, query.compass)
        for level_id in site.level_ids
    }
    any_ctx = next(iter(contexts.values()))
    scale = 1.0
    if query.truth.image_width_px and any_ctx.video is not None:
        scale = any_ctx.video.info.width / query.truth.image_width_px
    folder = plan.run_folder(query.id)
    rows = {}
    for name, selection in plan.selections.items():
        try:
            locations = site.run_levels(
                contexts, selection, lambda level_id: Workspace(folder / "levels" / level_id)
            )
            choice = choose_level(site.levels, locations)
            location = with_level(locations, choice)
            row = query_row(query, name, location, scale)
        except SweepLocError as exc:
            rows[name] = failed_row(query.id, name, str(exc))
            continue
        except Exception as exc:  # one variant's crash must not stop the others
            log.warning("query %s, variant %s: %s", query.id, name, traceback.format_exc())
            rows[name] = failed_row(query.id, name, f"internal error: {type(exc).__name__}: {exc}")
            continue
        # What the query cost: the stages on every level, not only on the level kept.
        row["stage_s"] = _summed_timings(loc for loc in locations.values() if loc is not None)
        row["level_runs"] = _level_runs(query, locations, choice.scores)
        rows[name] = row
        if plan.plot_queries:
            _plot_query(plan, site.level(choice.level.id), query, name, location)
    write_json_atomic(plan.rows_path(query.id), {"query": query.id, "variants": rows})
    return rows


def _level_runs(query: DatasetQuery, locations: dict, scores: dict) -> dict:
    """Per level: localized there, its error and its score; the error on the query's own
    level is what the query would give with --level (metrics: `true_level_*`)."""
    runs = {}
    for level_id, location in locations.items():
        xy = None if location is None or not location.success else location.xy_m
        runs[level_id] = {
            "success": xy is not None,
            "error_m": position_error_m(xy, query.truth.position_xy_m),
            "score": scores.get(level_id),
            "seconds": None if location is None else location.timings_s.get("total"),
        }
    return runs


def _summed_timings(locations) -> dict[str, float]:
    total: dict[str, float] = {}
    for location in locations:
        for kind, seconds in location.timings_s.items():
            if kind != "total":
                total[kind] = total.get(kind, 0.0) + seconds
    return total


def _all_failed(plan: EvalPlan, query: DatasetQuery, reason: str) -> dict:
    rows = {name: failed_row(query.id, name, reason) for name in plan.selections}
    write_json_atomic(plan.rows_path(query.id), {"query": query.id, "variants": rows})
    return rows


def failed_row(query_id: str, variant: str, reason: str) -> dict:
    return {"query": query_id, "variant": variant, "error": reason}


def _run_variant(
    plan: EvalPlan,
    site: Site,
    ctx: StageContext,
    query: DatasetQuery,
    name: str,
    selection: Selection,
    scale: float,
) -> dict:
    from sweeploc_cli.core.workspace import Workspace

    workspace = Workspace(plan.run_folder(query.id))
    try:
        site.check_inputs(ctx, selection)
        location = site.run(ctx, selection, workspace)
        row = query_row(query, name, location, scale)  # a malformed truth fails here
    except SweepLocError as exc:
        return failed_row(query.id, name, str(exc))
    except Exception as exc:  # one variant's crash must not stop the others
        log.warning("query %s, variant %s: %s", query.id, name, traceback.format_exc())
        return failed_row(query.id, name, f"internal error: {type(exc).__name__}: {exc}")
    if plan.plot_queries:
        _plot_query(plan, site, query, name, location)
    return row


def query_row(query: DatasetQuery, variant: str, result: Location, scale: float = 1.0) -> dict:
    """The per-query metrics of one variant's run (what metrics.summarise adds up)."""
    truth = query.truth
    observations = result.artifacts["identify"].data.get("observations", [])
    found = found_sequence(result)
    precision, recall = keyframe_precision_recall(observations, truth.frames, scale)
    success = bool(result.success)  # the Location's: a level choice may refuse a fix
    used = [lm for lm in result.landmarks if lm.get("inlier", True)]
    return {
        "query": query.id,
        "variant": variant,
        "error": None,
        "success": success,
        "reason": result.reason,
        "xy_m": result.xy_m,
        "truth_xy_m": list(truth.position_xy_m),
        "error_m": position_error_m(result.xy_m, truth.position_xy_m) if success else None,
        "crb_m": result.crb_m,
        "uncertainty_m": result.uncertainty_m if success else None,
        "covariance_m2": result.covariance_m2 if success else None,
        "mahalanobis2": mahalanobis2(result.xy_m, truth.position_xy_m, result.covariance_m2)
        if success
        else None,
        "region_dof": (result.regions or {}).get("dof") if success else None,
        "low_confidence": result.low_confidence if success else None,
        "identification": identification_accuracy(truth.landmark_sequence, found),
        "keyframe_precision": precision,
        "keyframe_recall": recall,
        "landmarks_used": len(used) if success else 0,
        "found_sequence": found,
        "stage_s": {kind: t for kind, t in result.timings_s.items() if kind != "total"},
        "stages": {kind: s["impl"] for kind, s in result.stages.items()},
        **_level_fields(query, result),
    }


def found_sequence(result: Location) -> list[str]:
    """The landmark sequence the pipeline found: the filter's labels, with the locate stage's
    own where it chose them (locate=joint's `key_frame_labels`). A key frame joint calls an
    outlier keeps the filter's label, as every other locator's outliers do: left out, joint
    alone would be scored on fewer labels than the filter gave (issue 17, stop 29)."""
    filtered = [o["landmark"] for o in result.artifacts["filter"].data.get("observations", [])]
    labels = result.artifacts["locate"].data.get("key_frame_labels")
    if isinstance(labels, list) and len(labels) == len(filtered):
        return [
            mine if isinstance(mine, str) else theirs
            for mine, theirs in zip(labels, filtered, strict=True)
        ]
    return filtered


def _level_fields(query: DatasetQuery, result: Location) -> dict:
    """A site with several levels: the level kept, how sure, and whether it is the query's."""
    if result.level is None:
        return {}
    chosen, truth = result.level["id"], query.level
    return {
        "level": chosen,
        "level_confidence": result.level["confidence"],
        "level_chosen_by": result.level["chosen_by"],
        "true_level": truth,
        # not localized anywhere: the level "kept" is no choice, so it is not right either
        "level_correct": None if truth is None else bool(result.success and chosen == truth),
    }


def _plot_query(plan: EvalPlan, site: Site, query: DatasetQuery, name: str, result: Location):
    path = plan.report_dir / "plots" / f"{safe_file_name(query.id)}-{name}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        site.plot(result, path)
    except SweepLocError as exc:  # a plot is a by-product: never fail the evaluation for it
        log.warning("query %s, variant %s: no plot (%s)", query.id, name, exc)
