"""The evaluation report: report.json (`sweeploc.report`, version 1), the terminal table, the CDF.

docs/evaluation.md describes every key.
"""

from __future__ import annotations

import time
from pathlib import Path

from sweeploc_cli import __version__
from sweeploc_cli.core.files import write_json_atomic
from sweeploc_cli.evaluate.metrics import (
    COVERAGE_LEVELS,
    RELIABILITY_LEVELS,
    coverage,
    error_cdf,
    summarise,
)

SCHEMA = "sweeploc.report"
SCHEMA_VERSION = 1


def build_report(
    dataset,
    site,
    variants: list,
    results: dict,
    skipped_variants: list[dict],
    command: list[str],
    wall_s: float,
) -> dict:
    """report.json's content from the per-query rows of every variant."""
    failed = [{"id": q.id, "reason": q.problem} for q in dataset.queries if q.problem]
    broken = 0  # queries that ran but no variant could evaluate: the query itself is broken
    for qid, rows in results.items():
        errors = {row.get("error") for row in rows.values()}
        if rows and None not in errors:
            failed.append({"id": qid, "reason": sorted(errors)[0]})
            broken += 1
    summary = {}
    for variant in variants:
        rows = [r[variant.name] for r in results.values() if variant.name in r]
        summary[variant.name] = {
            "label": variant.title,
            "spec": variant.spec(),
            "stages": _stages_of(rows),
            **summarise(rows),
            "failures": _reasons(rows),
        }
    return {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "generator": f"sweeploc {__version__} eval",
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "command": command,
        "dataset": {
            "name": dataset.name,
            "path": str(Path(dataset.root).resolve()),
            "queries_listed": len(dataset.queries),
            # counted from the rows, not the failures: an id listed twice fails its second
            # entry while its first still ran
            "queries_evaluated": len(results) - broken,
        },
        "site": {"name": site.name, "path": str(Path(site.folder).resolve())},
        "wall_s": round(wall_s, 2),
        "failed_queries": failed,
        "skipped_variants": skipped_variants,
        "variants": summary,
        "queries": {qid: results[qid] for qid in sorted(results)},
    }


def _stages_of(rows: list[dict]) -> dict | None:
    for row in rows:
        if row.get("stages"):
            return row["stages"]
    return None


def _reasons(rows: list[dict]) -> dict[str, int]:
    """How often each reason stopped a query: a run error, or a localization that failed."""
    counts: dict[str, int] = {}
    for row in rows:
        reason = row["error"] if row.get("error") else (None if row["success"] else row["reason"])
        if reason:
            counts[reason] = counts.get(reason, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: -kv[1]))


def write_report(folder: Path, report: dict) -> Path:
    path = Path(folder) / "report.json"
    write_json_atomic(path, report)
    return path


# -- terminal table --------------------------------------------------------------------------

COLUMNS = (
    ("variant", "name", None),
    ("n", "queries", "{:d}"),
    ("mean m", "mean_error_m", "{:.2f}"),
    ("median m", "median_error_m", "{:.2f}"),
    ("p80 m", "p80_error_m", "{:.2f}"),
    ("p90 m", "p90_error_m", "{:.2f}"),
    ("success", "success_rate", "{:.1%}"),
    ("<0.5 m", "within_0.5", "{:.0%}"),
    ("<1 m", "within_1", "{:.0%}"),
    ("ident.", "identification_accuracy", "{:.1%}"),
    ("key P", "keyframe_precision", "{:.1%}"),
    ("key R", "keyframe_recall", "{:.1%}"),
    ("in 68%", "coverage_68", "{:.0%}"),
    ("in 95%", "coverage_95", "{:.0%}"),
    ("sure >5m", "confident_over_5", "{}"),
    ("lm used", "landmarks_used_mean", "{:.1f}"),
    ("err/CRB", "error_to_crb_mean", "{:.2f}"),
    ("s/query", "seconds_per_query", "{:.2f}"),
)


def report_table(report: dict):
    from rich.table import Table

    table = Table(title=f"{report['dataset']['name']} on {report['site']['name']}")
    columns = list(COLUMNS)
    if any("level_accuracy" in m for m in report["variants"].values()):
        columns.insert(5, ("level", "level_accuracy", "{:.1%}"))  # a site with several levels
    for header, _, _ in columns:
        table.add_column(header, justify="left" if header == "variant" else "right")
    for name, metrics in report["variants"].items():
        seconds = sum(metrics["stage_median_s"].values()) or None
        within = {f"within_{d}": share for d, share in (metrics.get("within_m") or {}).items()}
        covered = {f"coverage_{p}": share for p, share in (metrics.get("coverage") or {}).items()}
        sure = metrics.get("confident_errors_over_m") or {}
        covered["confident_over_5"] = sure.get("5")
        metrics = {**metrics, **within, **covered, "name": name, "seconds_per_query": seconds}
        table.add_row(*(_cell(metrics.get(key), fmt) for _, key, fmt in columns))
    return table


def _cell(value, fmt) -> str:
    if value is None:
        return "n/a"
    return fmt.format(value) if fmt else str(value)


# -- plots -----------------------------------------------------------------------------------


def plot_error_cdf(report: dict, path: Path) -> Path:
    """Error CDF per variant (the paper's Fig. 13-14), written atomically as a PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from sweeploc_cli.plot import save_figure_atomically

    fig = Figure(figsize=(6.4, 4.4), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    longest = 1.0
    for name, metrics in report["variants"].items():
        errors = [
            row["error_m"]
            for rows in report["queries"].values()
            if (row := rows.get(name)) and row.get("error") is None and row.get("success")
        ]
        if not errors:
            continue
        x, share = error_cdf(errors)
        # each query that was not localized counts as an error beyond the plot's right edge
        share = share * len(errors) / max(metrics["queries"], 1)
        ax.step([0.0, *x], [0.0, *share], where="post", label=metrics["label"])
        longest = max(longest, float(x[min(len(x) - 1, int(0.95 * len(x)))]))
    ax.set_xlim(0, longest * 1.15)
    ax.set_ylim(0, 1)
    ax.set_xlabel("localization error (m)")
    ax.set_ylabel("share of queries")
    ax.set_title(f"Error CDF: {report['dataset']['name']} ({report['site']['name']})")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    save_figure_atomically(fig, Path(path))
    return Path(path)


def plot_reliability(report: dict, path: Path) -> Path | None:
    """Stated against observed coverage of the reported covariance, per variant: a variant on
    the diagonal states its uncertainty honestly; below it, over-confidently. None when no
    variant reports a covariance."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from sweeploc_cli.plot import save_figure_atomically

    curves = {}
    for name, metrics in report["variants"].items():
        rows = [
            row
            for rows in report["queries"].values()
            if (row := rows.get(name)) and row.get("mahalanobis2") is not None
        ]
        if rows:
            d2, dofs = [r["mahalanobis2"] for r in rows], [r.get("region_dof") for r in rows]
            observed = coverage(d2, dofs, RELIABILITY_LEVELS)
            curves[metrics["label"]] = [observed[f"{100 * p:g}"] for p in RELIABILITY_LEVELS]
    if not curves:
        return None
    fig = Figure(figsize=(5.2, 5.0), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="honest")
    for label, observed in curves.items():
        ax.plot(RELIABILITY_LEVELS, observed, marker=".", label=label)
    for p in COVERAGE_LEVELS:
        ax.axvline(p, color="0.85", lw=0.8, zorder=0)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("stated coverage of the uncertainty region")
    ax.set_ylabel("share of localized queries with the truth inside")
    ax.set_title(f"Reliability: {report['dataset']['name']} ({report['site']['name']})")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    save_figure_atomically(fig, Path(path))
    return Path(path)
