"""`sweeploc eval`: a data set of sweeps through one or more pipelines, with the paper's metrics."""

from __future__ import annotations

import logging
import os
import sys
import time
from pathlib import Path

import click
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from sweeploc_cli.cli.common import (
    emit_json,
    group_settings,
    load_site_or_fail,
    stderr,
    stdout,
)
from sweeploc_cli.cli.pipeline import stage_options
from sweeploc_cli.errors import InputError

log = logging.getLogger(__name__)
TABLE_WIDTH = 132


def register(cli: click.Group) -> None:
    cli.add_command(eval_cmd)


@click.command("eval")
@click.argument("dataset", type=click.Path(path_type=Path))
@click.option("--site", type=click.Path(path_type=Path), required=True)
@stage_options
@click.option(
    "--variant",
    "variant_specs",
    multiple=True,
    metavar="NAME:KIND=IMPL[,...]",
    help="A pipeline to evaluate (repeatable), e.g. w-argmax:filter=argmax.",
)
@click.option(
    "--paper",
    is_flag=True,
    help="Add the paper's comparison set: hmm+ga, argmax, mean, Sextant, MoVIPS, and robust.",
)
@click.option(
    "--jobs",
    type=click.IntRange(min=1),
    default=os.cpu_count() or 1,
    show_default="the core count",
    help="Queries run in parallel.",
)
@click.option(
    "--report",
    "report_dir",
    type=click.Path(path_type=Path),
    help="Folder for report.json, plots and the run folders (default eval-DATASET_NAME/).",
)
@click.option(
    "--plots",
    type=click.Choice(["none", "cdf", "all"]),
    default="cdf",
    show_default=True,
    help="cdf: the error CDF; all: also one floor plan per query and variant.",
)
@click.option("--limit", type=click.IntRange(min=1), help="Evaluate only the first N queries.")
@click.option("--json", "as_json", is_flag=True, help="Print report.json instead of the table.")
def eval_cmd(
    dataset, site, choices, settings, variant_specs, paper, jobs, report_dir, plots, limit, as_json
) -> None:
    """Localize every query of DATASET on SITE and report the paper's metrics per variant.

    --stage and --set apply to every variant; a variant's own choices override them.
    """
    from sweeploc_cli.core.files import ensure_writable_dir
    from sweeploc_cli.core.registry import stage_registry
    from sweeploc_cli.evaluate.dataset_reader import load_dataset
    from sweeploc_cli.evaluate.report import (
        build_report,
        plot_error_cdf,
        report_table,
        write_report,
    )
    from sweeploc_cli.evaluate.runner import EvalPlan
    from sweeploc_cli.sitebuild.tables import load_site_build

    registry = stage_registry()
    loaded = load_site_or_fail(site)
    build = load_site_build(loaded)
    data = load_dataset(dataset, loaded, limit)
    if data.site_name and data.site_name != loaded.name:
        stderr.print(
            f"[yellow]Warning:[/] data set {data.name} was made for site {data.site_name}, "
            f"not {loaded.name}",
            highlight=False,
        )
    variants, selections, skipped = _variants(
        registry, build, variant_specs, paper, dict(choices), group_settings(settings)
    )
    for entry in skipped:
        stderr.print(f"[bold red]Error:[/] {entry['reason']}; skipping it", highlight=False)
    if not selections:
        raise InputError("no variant to evaluate")
    _prepare(registry, site, selections, skipped, variants)
    kept = {}
    for variant in variants:  # the first of a repeated name is the one that was resolved
        if variant.name in selections:
            kept.setdefault(variant.name, variant)
    variants = list(kept.values())
    folder = ensure_writable_dir(report_dir or Path.cwd() / f"eval-{data.name}")
    plan = EvalPlan(
        site=Path(site),
        selections=selections,
        report_dir=folder,
        plot_queries=plots == "all",
        threads_per_job=max(1, (os.cpu_count() or 1) // jobs),
    )
    started = time.perf_counter()
    try:
        results = _run(plan, data.usable, jobs)
    except KeyboardInterrupt:
        stderr.print(
            f"[bold red]Interrupted.[/] Finished queries are kept in {folder}; run the same "
            "command again to resume.",
            highlight=False,
        )
        sys.exit(130)
    report = build_report(
        data, loaded, variants, results, skipped, sys.argv, time.perf_counter() - started
    )
    path = write_report(folder, report)
    if plots != "none" and any(v["localized"] for v in report["variants"].values()):
        plot_error_cdf(report, folder / "error_cdf.png")
    _finish(report, path, as_json, report_table)


def _variants(registry, build, specs, paper, base_choices, base_settings):
    """The variants to run and their resolved selections; bad ones are skipped with a reason."""
    from sweeploc_cli.core.selection import resolve_selection
    from sweeploc_cli.evaluate.variants import DEFAULT_VARIANT, PAPER_VARIANTS, parse_variant

    variants, skipped = [], []
    for spec in specs:
        try:
            variants.append(parse_variant(spec))
        except InputError as exc:
            skipped.append({"spec": spec, "reason": str(exc)})
    if paper:
        variants += [v for v in PAPER_VARIANTS if v.name not in {w.name for w in variants}]
    if not variants and not skipped:
        variants = [DEFAULT_VARIANT]
    selections, names = {}, set()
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


def _prepare(registry, site, selections, skipped, variants) -> None:
    """Let stages build what they share (the baselines' image databases) once, before the pool."""
    from sweeploc_cli.query import Query, open_context

    ctx = open_context(Query(site))
    for name, selection in list(selections.items()):
        for kind in selection.names:
            stage = selection.stage(registry, kind)
            if callable(getattr(stage, "prepare", None)):
                try:
                    stage.prepare(ctx)
                except InputError as exc:
                    spec = next(v.spec() for v in variants if v.name == name)
                    skipped.append({"spec": spec, "reason": f"variant {name}: {exc}"})
                    stderr.print(f"[bold red]Error:[/] variant {name}: {exc}; skipping it")
                    selections.pop(name)
                    break


def _run(plan, queries, jobs) -> dict:
    from sweeploc_cli.evaluate.runner import evaluate

    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    failures = 0
    with Progress(*columns, console=stderr) as bar:
        task = bar.add_task(f"{len(plan.selections)} variants", total=len(queries))

        def advance(query_id, rows):
            nonlocal failures
            failures += any(r.get("error") for r in rows.values())
            label = f"{len(plan.selections)} variants" + (
                f", {failures} with errors" if failures else ""
            )
            bar.update(task, advance=1, description=label)

        return evaluate(plan, queries, jobs, advance)


def _finish(report: dict, path: Path, as_json: bool, report_table) -> None:
    if as_json:
        emit_json(report)
    else:
        console = stdout
        if not stdout.is_terminal:  # rich assumes 80 columns in a pipe: too few for the table
            console = Console(width=TABLE_WIDTH)
        console.print(report_table(report))
        stdout.print(f"report: {path}")
    for failed in report["failed_queries"]:
        stderr.print(f"[yellow]query {failed['id']} failed:[/] {failed['reason']}", highlight=False)
    listed = report["dataset"]["queries_listed"]
    evaluated = report["dataset"]["queries_evaluated"]
    if report["failed_queries"]:
        stderr.print(
            f"{len(report['failed_queries'])} of {listed} queries failed; "
            f"{evaluated} evaluated (reasons in {path.name} -> failed_queries)",
            highlight=False,
        )
    if evaluated == 0:
        sys.exit(1)
