"""One evaluation from start to report: data set, variants, the run over all queries, report.json.

What `sweeploc eval` and `api.evaluate` share; the command adds only the progress bar, the
table and the exit code.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sweeploc_cli.core.files import ensure_writable_dir
from sweeploc_cli.core.registry import StageRegistry, stage_registry
from sweeploc_cli.core.selection import Selection, resolve_selection
from sweeploc_cli.errors import InputError
from sweeploc_cli.evaluate.dataset_reader import load_dataset
from sweeploc_cli.evaluate.report import (
    build_report,
    plot_error_cdf,
    plot_reliability,
    write_report,
)
from sweeploc_cli.evaluate.runner import EvalPlan, evaluate
from sweeploc_cli.evaluate.variants import DEFAULT_VARIANT, PAPER_VARIANTS, Variant, parse_variant
from sweeploc_cli.models.levels import level_folders, read_levels
from sweeploc_cli.models.site import Site, load_site
from sweeploc_cli.models.site_build import SiteBuild
from sweeploc_cli.sitebuild.tables import load_site_build

log = logging.getLogger(__name__)
PLOTS = ("none", "cdf", "all")


def run_evaluation(
    dataset: Path,
    site: Path,
    *,
    variant_specs: list[str],
    paper: bool = False,
    choices: dict[str, str] | None = None,
    settings: dict[str, dict[str, Any]] | None = None,
    jobs: int = 1,
    report_dir: Path | None = None,
    plots: str = "cdf",
    limit: int | None = None,
    progress: Callable[[str, dict], None] | None = None,
    started: Callable[[EvalPlan, int], None] | None = None,
    command: list[str] | None = None,
    scheduler: str | None = None,
    level: str | None = None,
) -> dict[str, Any]:
    """report.json's dict; the report, its plots and the run folders go to `report_dir`.

    A site with several levels: each query runs on every level and the best is kept (the
    report scores the choice), or on `level` alone, with the data set's queries taken on other
    levels left out.

    scheduler: a Dask scheduler's address (tcp://HOST:8786): its workers run the queries, one
    thread each, instead of a local pool of `jobs` processes (docs/scale.md).

    progress(query_id, rows) after each query; started(plan, queries) once the variants are
    resolved and the pool is about to start. A KeyboardInterrupt leaves the finished queries
    in place: the same call resumes.
    """
    if plots not in PLOTS:
        raise InputError(f"plots must be one of {', '.join(PLOTS)}, not {plots!r}")
    registry = stage_registry()
    on_levels = opened_levels(site, level)  # every level of a site with several, or one site
    loaded, build = next(iter(on_levels.values()))
    checked_on = {k: v[0] for k, v in on_levels.items()} if level is None else loaded
    data = load_dataset(dataset, checked_on, limit)
    if level is not None:
        _skip_other_levels(data, level)
    levels = read_levels(site) if level is None else None
    about = levels or loaded  # what the report names: the site with its levels, or the one
    if data.site_name and data.site_name != about.name:
        log.warning(
            "data set %s was made for site %s, not %s", data.name, data.site_name, about.name
        )
    # The stages are resolved on the first level's build: every level is built alike.
    variants, selections, skipped = resolve_variants(
        registry, build, variant_specs, paper, dict(choices or {}), dict(settings or {})
    )
    for level_site, level_build in on_levels.values():
        prepare_stages(registry, level_site, level_build, selections, skipped, variants)
    if data.usable and not any(q.has_clip_truth() for q in data.usable):
        skip_clip_truth_readers(registry, selections, skipped, variants)
    if not selections:
        reasons = "; ".join(entry["reason"] for entry in skipped)
        raise InputError("no variant to evaluate" + (f" ({reasons})" if reasons else ""))
    variants = _resolved(variants, selections)
    folder = ensure_writable_dir(report_dir or Path.cwd() / f"eval-{data.name}")
    plan = EvalPlan(
        site=Path(about.folder),
        selections=selections,
        report_dir=folder,
        plot_queries=plots == "all",
        threads_per_job=1 if scheduler else max(1, (os.cpu_count() or 1) // jobs),
    )
    if started is not None:
        started(plan, len(data.usable))
    began = time.perf_counter()
    shared = [Path(dataset), Path(site)]  # what a cluster's workers must see
    results = evaluate(plan, data.usable, jobs, progress, scheduler, shared)
    report = build_report(
        data,
        about,
        variants,
        results,
        skipped,
        list(sys.argv if command is None else command),
        time.perf_counter() - began,
    )
    write_report(folder, report)
    if plots != "none" and any(v["localized"] for v in report["variants"].values()):
        plot_error_cdf(report, folder / "error_cdf.png")
        plot_reliability(report, folder / "reliability.png")
    return report


def opened_levels(site: Path, level: str | None) -> dict[str | None, tuple[Site, SiteBuild]]:
    """{level id: (site pack, build)} of every level an evaluation runs on: all of a site
    with several levels, or the one named; {None: ...} for a single-level site."""
    return {
        None if lv is None else lv.id: (pack := load_site(folder), load_site_build(pack))
        for lv, folder in level_folders(site, level)
    }


def _skip_other_levels(data, level: str) -> None:
    for query in data.queries:
        if query.problem is None and query.level is not None and query.level != level:
            query.problem = f"taken on level {query.level}, and eval runs --level {level}"


def resolve_variants(
    registry: StageRegistry,
    build: SiteBuild,
    specs: list[str],
    paper: bool,
    base_choices: dict[str, str],
    base_settings: dict[str, dict[str, Any]],
) -> tuple[list[Variant], dict[str, Selection], list[dict[str, str]]]:
    """The variants to run and their resolved selections; bad ones are skipped with a reason."""
    variants: list[Variant] = []
    skipped: list[dict[str, str]] = []
    for spec in specs:
        try:
            variants.append(parse_variant(spec))
        except InputError as exc:
            skipped.append({"spec": spec, "reason": str(exc)})
    if paper:
        variants += [v for v in PAPER_VARIANTS if v.name not in {w.name for w in variants}]
    if not variants and not skipped:
        variants = [DEFAULT_VARIANT]
    selections: dict[str, Selection] = {}
    names: set[str] = set()
    for variant in variants:
        if variant.name in names:
            skipped.append(
                {"spec": variant.spec(), "reason": f"variant {variant.name} is named twice"}
            )
            continue
        names.add(variant.name)
        merged = {k: dict(v) for k, v in base_settings.items()}
        for kind, conf in variant.settings.items():
            merged.setdefault(kind, {}).update(conf)
        try:
            selections[variant.name] = resolve_selection(
                registry, {**base_choices, **variant.choices}, merged, build=build
            )
        except InputError as exc:
            skipped.append({"spec": variant.spec(), "reason": f"variant {variant.name}: {exc}"})
    return variants, selections, skipped


def prepare_stages(registry, site, build, selections, skipped, variants) -> None:
    """Let stages build what they share (the baselines' image databases) once, before the pool;
    a variant whose stage cannot is skipped with the reason."""
    from sweeploc_cli.core.context import StageContext

    ctx = StageContext(site=site, build=build)
    for name, selection in list(selections.items()):
        for kind in selection.names:
            try:
                selection.stage(registry, kind).prepare(ctx)
            except InputError as exc:
                spec = next(v.spec() for v in variants if v.name == name)
                skipped.append({"spec": spec, "reason": f"variant {name}: {exc}"})
                selections.pop(name)
                break


def skip_clip_truth_readers(registry, selections, skipped, variants) -> None:
    """A data set recorded by hand has truths with positions only: a variant whose stage
    reads the simulator's per-frame truth (detect=oracle, Sextant's confirm=truth) would fail
    on every query, so it is skipped once with the reason instead."""
    for name, selection in list(selections.items()):
        for kind in selection.names:
            try:
                reads = selection.stage(registry, kind).reads_clip_truth()
                reason = (
                    f"{kind}={selection.names[kind]} reads each clip's simulator truth.json "
                    "with frames, and this data set's truths hold positions only"
                )
            except InputError as exc:
                reads, reason = True, str(exc)
            if reads:
                spec = next(v.spec() for v in variants if v.name == name)
                skipped.append({"spec": spec, "reason": f"variant {name}: {reason}"})
                selections.pop(name)
                break


def _resolved(variants: list[Variant], selections: dict[str, Selection]) -> list[Variant]:
    kept: dict[str, Variant] = {}
    for variant in variants:  # the first of a repeated name is the one that was resolved
        if variant.name in selections:
            kept.setdefault(variant.name, variant)
    return list(kept.values())
