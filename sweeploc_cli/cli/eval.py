"""`sweeploc eval`: a data set of sweeps through one or more pipelines, with the paper's metrics."""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

import click
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from sweeploc_cli.cli.common import (
    emit_json,
    group_settings,
    level_option,
    stderr,
    stdout,
)
from sweeploc_cli.cli.pipeline import stage_options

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
@click.option(
    "--scheduler",
    metavar="tcp://HOST:PORT",
    help="Run the queries on this Dask cluster's workers instead of --jobs local processes "
    "(needs sweeploc[dask] and a shared file system: docs/scale.md).",
)
@click.option("--limit", type=click.IntRange(min=1), help="Evaluate only the first N queries.")
@level_option("Run on this level only (default: a site's every level, the best kept per query).")
@click.option("--json", "as_json", is_flag=True, help="Print report.json instead of the table.")
def eval_cmd(
    dataset,
    site,
    choices,
    settings,
    variant_specs,
    paper,
    jobs,
    report_dir,
    plots,
    scheduler,
    limit,
    level,
    as_json,
) -> None:
    """Localize every query of DATASET on SITE and report the paper's metrics per variant.

    --stage and --set apply to every variant; a variant's own choices override them.
    """
    from sweeploc_cli.cli.sites import each_level
    from sweeploc_cli.evaluate.report import report_table
    from sweeploc_cli.evaluate.session import run_evaluation

    each_level(site, level)  # one line for an invalid site (or level)
    with _EvalBar() as bar:
        try:
            report = run_evaluation(
                dataset,
                site,
                variant_specs=list(variant_specs),
                paper=paper,
                choices=dict(choices),
                settings=group_settings(settings),
                jobs=jobs,
                report_dir=report_dir,
                plots=plots,
                limit=limit,
                progress=bar.query_done,
                started=bar.start_queries,
                scheduler=scheduler,
                level=level,
            )
        except KeyboardInterrupt:
            bar.stop()
            stderr.print(
                f"[bold red]Interrupted.[/] Finished queries are kept in {bar.folder}; run the "
                "same command again to resume.",
                highlight=False,
            )
            sys.exit(130)
    for entry in report["skipped_variants"]:
        stderr.print(f"[bold red]Error:[/] {escape(entry['reason'])}; skipped it", highlight=False)
    _finish(report, Path(bar.folder) / "report.json", as_json, report_table)


class _EvalBar(Progress):
    """One bar over the queries, counting those with errors as they finish."""

    def __init__(self):
        columns = (
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
        )
        super().__init__(*columns, console=stderr)
        self.task = None
        self.folder = None
        self.failures = 0

    def start_queries(self, plan, queries: int) -> None:
        self.folder = plan.report_dir
        self.task = self.add_task(f"{len(plan.selections)} variants", total=queries)

    def query_done(self, query_id, rows) -> None:
        self.failures += any(r.get("error") for r in rows.values())
        errors = f", {self.failures} with errors" if self.failures else ""
        self.update(self.task, advance=1, description=f"{len(rows)} variants{errors}")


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
        reason = escape(failed["reason"])
        stderr.print(f"[yellow]query {escape(failed['id'])} failed:[/] {reason}", highlight=False)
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
