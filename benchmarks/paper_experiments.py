"""The paper's experiment sweeps (SweepLoc 7.2-7.3, Fig. 12-21), each a small function over
`sweeploc eval`.

    python benchmarks/paper_experiments.py [NAMES...] [--quick] [--queries N] [--jobs 2]
        [--site-dir DIR] [--stage KIND=IMPL] [--set KIND.KEY=VALUE] [--list]

NAMES are fig12 ... fig21, and fig21b (Fig. 21 with compass noise correlated over 0.5 s, so
that it survives the pipeline's compass smoothing); `--list` says what each is; none = all.
fig12 and fig19 share one sweep (video resolution), and so do fig16 and fig17 (detector
threshold delta): asking for both runs it once. Every point of a sweep is one `sweeploc
eval` in a subprocess, with its own report folder under
benchmarks/.cache/paper_experiments/reports/, whose `runs/` (the stage artifacts per query)
is shared by every experiment on the same data set: variants and experiments that share
detect, track and identify compute them once, and a rerun only computes what is missing.

The data sets: the base set is benchmarks/.cache/food_plaza-100-seed2 (make-dataset
defaults, seed 2), of which the first N queries are used (N = 30, 3 with --quick); the mall
set for Fig. 14 is benchmarks/.cache/mall-50-seed2. The others are derived from the base set
by experiment_datasets.py (compass noise, trimmed clips, resized frames, pedestrians
removed) into benchmarks/.cache/ beside it. Fig. 12's "w/o Data-Aug" detector is trained once
(7-13 min on 2 cores) into benchmarks/.cache/paper_experiments/cnn-noaug/; --quick skips it.

Output: one markdown table per experiment on stdout (with the command and the date), the rows
in benchmarks/.cache/paper_experiments/<name>.json and every experiment's latest table in
benchmarks/.cache/paper_experiments/tables.md (--quick: the quick/ folder beside them), to be
pasted into docs/results.md.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(REPO), str(Path(__file__).resolve().parent)]

import experiment_datasets as datasets  # noqa: E402
from experiment_tables import Column, section, write_tables  # noqa: E402
from noaug_cnn import noaug_weights  # noqa: E402

CACHE = REPO / "benchmarks" / ".cache"
OUT = CACHE / "paper_experiments"
BASE_DATASET = "food_plaza-100-seed2"
MALL_DATASET = "mall-50-seed2"

# The pipelines compared (paper 7.1): SweepLoc is hmm + ga; "w/o Seq-Id" replaces the HMM by
# each key frame's argmax, "w/o Opt" the GA by the mean of the intersections; robust is this
# project's default locator.
SWEEPLOC = ("sweeploc", "filter=hmm,locate=ga")
WO_SEQ_ID = ("wo-seq-id", "filter=argmax,locate=ga")
WO_OPT = ("wo-opt", "filter=hmm,locate=mean")
ROBUST = ("robust", "filter=hmm,locate=robust")

# Seeds of the random parts of derived data sets (one per experiment, fixed).
TRIM_SEED = 18
NOISE_SEED = 21
NOISE_CORRELATION_S = 0.5  # fig21b: about one independent compass error per key frame


@dataclass
class Config:
    """Where the sites and data live, how much to run, and what every eval gets."""

    site_dir: Path = REPO / "site_packs"  # holds the site packs (food_plaza, mall)
    queries: int = 30  # per point: the first N queries of each data set
    quick: bool = False
    jobs: int = 2
    site_name: str = "food_plaza"
    base: Path = CACHE / BASE_DATASET
    mall: Path = CACHE / MALL_DATASET
    cache: Path = CACHE  # where derived data sets are written
    out: Path = OUT  # reports, rows and tables
    eval_args: tuple[str, ...] = ()  # --stage/--set given to every eval
    evaluated: list[str] = field(default_factory=list)  # data sets run_eval has used
    log: Callable[[str], None] = field(default=lambda text: print(text, file=sys.stderr))

    @property
    def site(self) -> Path:
        return self.site_dir / self.site_name

    @property
    def results(self) -> Path:
        return self.out / "quick" if self.quick else self.out

    def pick(self, full: list, quick: list) -> list:
        return quick if self.quick else full


# -- running eval ----------------------------------------------------------------------------


def run_eval(
    cfg: Config, tag: str, dataset: Path, variants: list[tuple[str, str]], extra=(), site=None
) -> dict:
    """report.json of `sweeploc eval DATASET` on the first cfg.queries queries."""
    site = Path(site or cfg.site)
    dataset = Path(dataset)
    cfg.evaluated.append(dataset.name)
    report_dir = cfg.out / "reports" / tag / dataset.name
    _share_runs(report_dir, cfg.out / "runs" / f"{site.name}-{dataset.name}")
    command = [sys.executable, "-m", "sweeploc_cli", "eval", str(dataset), "--site", str(site)]
    command += ["--limit", str(cfg.queries), "--jobs", str(cfg.jobs), "--report", str(report_dir)]
    command += ["--plots", "none", "--json", *cfg.eval_args, *extra]
    for name, spec in variants:
        command += ["--variant", f"{name}:{spec}"]
    cfg.log(f"$ {shlex.join(_short(command))}")
    done = subprocess.run(command, stdout=subprocess.DEVNULL, cwd=REPO)
    if done.returncode != 0:
        raise RuntimeError(f"eval failed (exit {done.returncode}): {shlex.join(command)}")
    return json.loads((report_dir / "report.json").read_text())


def _share_runs(report_dir: Path, runs: Path) -> None:
    """REPORT/runs -> one run cache per (site, data set), whichever experiment fills it."""
    report_dir.mkdir(parents=True, exist_ok=True)
    runs.mkdir(parents=True, exist_ok=True)
    link = report_dir / "runs"
    if not link.is_symlink():
        if link.exists():  # a report folder from a plain eval: keep its runs as the cache
            return
        os.symlink(os.path.relpath(runs, report_dir), link)


def _short(command: list[str]) -> list[str]:
    return ["sweeploc", *command[3:]] if command[1:3] == ["-m", "sweeploc_cli"] else command


METRICS = (
    "queries", "localized", "success_rate", "mean_error_m", "median_error_m", "p80_error_m",
    "p90_error_m", "identification_accuracy", "keyframe_precision", "keyframe_recall",
    "landmarks_used_mean",
)  # fmt: skip


def variant_rows(report: dict, point: dict, names: dict[str, str] | None = None) -> list[dict]:
    """One row per variant of the report: the point, the variant and its metrics.

    names maps report variant names to the row's (e.g. sweeploc-d0.3 -> sweeploc).
    """
    rows = []
    for name, summary in report["variants"].items():
        per_query = [r[name] for r in report["queries"].values() if not r[name].get("error")]
        totals = [sum(r["stage_s"].values()) for r in per_query]
        rows.append(
            {
                **point,
                "variant": (names or {}).get(name, name),
                "label": summary["label"],
                **{k: summary.get(k) for k in METRICS},
                "query_time_median_s": round(float(np.median(totals)), 3) if totals else None,
            }
        )
    for skipped in report.get("skipped_variants", []):
        name = skipped["spec"].partition(":")[0]
        rows.append(
            {**point, "variant": (names or {}).get(name, name), "skipped": skipped["reason"]}
        )
    return rows


# -- the sweeps ------------------------------------------------------------------------------


def resolution_sweep(cfg: Config) -> list[dict]:
    """Fig. 12 and 19: every frame resized; identification accuracy (hmm, argmax, and the
    detector trained without augmentation) and the localization error."""
    width, height = _base_size(cfg)
    sizes = cfg.pick(
        [(320, 240), (480, 360), (640, 480), (800, 600), (1024, 768)], [(320, 240), (800, 600)]
    )
    variants = [SWEEPLOC, WO_SEQ_ID, ROBUST]
    weights = None if cfg.quick else noaug_weights(cfg)
    if weights is not None:
        variants += [
            ("noaug-hmm", f"detect.weights={weights},filter=hmm,locate=ga"),
            ("noaug-argmax", f"detect.weights={weights},filter=argmax,locate=ga"),
        ]
    rows = []
    for w, h in sizes:
        scale = (round(width * w / 800), round(height * h / 600))  # the sizes are for 800x600
        if scale == (width, height):
            data = cfg.base  # the clips as rendered: no re-encoding
        else:
            data = datasets.resized_dataset(
                cfg.base, _derived(cfg, f"{scale[0]}x{scale[1]}"), scale, cfg.queries, cfg.jobs
            )
        report = run_eval(cfg, "resolution", data, variants)
        rows += variant_rows(report, {"resolution": f"{scale[0]}x{scale[1]}"})
    if weights is None:
        rows += [
            {"resolution": f"{w}x{h}", "variant": v, "skipped": "not trained with --quick"}
            for w, h in sizes
            for v in ("noaug-hmm", "noaug-argmax")
        ]
    return rows


def paper_sweep(cfg: Config, dataset: Path, site: Path) -> list[dict]:
    """Fig. 13 and 14: the paper's comparison set (`eval --paper`) on one venue."""
    report = run_eval(cfg, "paper", dataset, [], extra=["--paper"], site=site)
    return variant_rows(report, {"site": site.name})


def fig13(cfg: Config) -> list[dict]:
    return paper_sweep(cfg, cfg.base, cfg.site)


def fig14(cfg: Config) -> list[dict]:
    mall = cfg.site_dir / "mall" / "levels" / "1"  # the paper's mall is one floor
    count = cfg.queries if cfg.quick else 50
    data = cfg.mall
    if not (data / "dataset.json").is_file() and cfg.quick:  # a small set of its own
        data = cfg.cache / f"mall-{count}-seed2"
    return paper_sweep(cfg, datasets.rendered_dataset(mall, data, count, 2), mall)


def pedestrian_sweep(cfg: Config) -> list[dict]:
    """Fig. 15: the base set (3 pedestrians per clip) against the same clips without any."""
    crowd = datasets.read_dataset(cfg.base).get("simulation", {}).get("pedestrians")
    empty = datasets.rerendered_dataset(
        cfg.base, _derived(cfg, "nopeds"), cfg.site, {"pedestrians": 0}, cfg.queries, cfg.jobs
    )
    rows = []
    for data, count in ((cfg.base, crowd), (empty, 0)):
        report = run_eval(cfg, "pedestrians", data, [SWEEPLOC, ROBUST])
        rows += variant_rows(report, {"pedestrians": count})
    return rows


def delta_sweep(cfg: Config) -> list[dict]:
    """Fig. 16 and 17: the detector threshold delta; key-frame precision and recall, and the
    error and success rate with and without the HMM. One eval: every delta is a variant."""
    deltas = cfg.pick([0.1, 0.3, 0.5, 0.7, 0.9], [0.3, 0.5, 0.7])
    variants, names = [], {}
    for delta in deltas:
        for name, spec in (SWEEPLOC, WO_SEQ_ID, ROBUST):
            variants.append((f"{name}-d{delta:g}", f"{spec},detect.delta={delta:g}"))
            names[variants[-1][0]] = name
    report = run_eval(cfg, "delta", cfg.base, variants)
    rows = []
    for delta in deltas:
        one = _only(report, [n for n, base in names.items() if n.endswith(f"-d{delta:g}")])
        rows += variant_rows(one, {"delta": delta}, names)
    return rows


def length_sweep(cfg: Config) -> list[dict]:
    """Fig. 18: a random window of L seconds of each clip (video and compass); error,
    success rate and the time per query. The untrimmed clips (6-8 s) close the table."""
    lengths = cfg.pick([2.0, 3.0, 4.0, 5.0, 6.0], [2.0, 4.0, 6.0])
    rows = []
    for length in lengths:
        out = _derived(cfg, f"trim{datasets.name_part(length)}s")
        data = datasets.trimmed_dataset(cfg.base, out, length, TRIM_SEED, cfg.queries, cfg.jobs)
        report = run_eval(cfg, "length", data, [SWEEPLOC, ROBUST])
        rows += variant_rows(report, {"length_s": length})
    report = run_eval(cfg, "length", cfg.base, [SWEEPLOC, ROBUST])
    return rows + variant_rows(report, {"length_s": "full"})


def ratio_sweep(cfg: Config) -> list[dict]:
    """Fig. 20: only a random share of the landmarks in the database (detect.landmark_ratio)."""
    ratios = cfg.pick([0.2, 0.4, 0.6, 0.8, 1.0], [0.2, 0.6, 1.0])
    count = len(json.loads((cfg.site / "site.json").read_text())["landmarks"])
    variants, names = [], {}
    for ratio in ratios:
        for name, spec in (SWEEPLOC, ROBUST):
            variants.append((f"{name}-r{ratio:g}", f"{spec},detect.landmark_ratio={ratio:g}"))
            names[variants[-1][0]] = name
    report = run_eval(cfg, "ratio", cfg.base, variants)
    rows = []
    for ratio in ratios:
        one = _only(report, [n for n in names if n.endswith(f"-r{ratio:g}")])
        in_database = min(count, max(2, round(ratio * count)))
        rows += variant_rows(one, {"landmark_ratio": ratio, "database": in_database}, names)
    return rows


def compass_noise_sweep(cfg: Config, correlation_s: float = 0.0) -> list[dict]:
    """Fig. 21: Gaussian noise of std s added to every compass reading, with the paper's
    optimisation (ga), ours (robust) and none (the mean of the intersections)."""
    stds = cfg.pick([0.0, 2.0, 4.0, 6.0, 8.0, 10.0], [0.0, 4.0, 10.0])
    tag = f"-ou{datasets.name_part(correlation_s)}s" if correlation_s > 0 else ""
    rows = []
    for std in stds:
        data = cfg.base
        if std > 0:
            out = _derived(cfg, f"compass{datasets.name_part(std)}{tag}")
            data = datasets.compass_noise_dataset(
                cfg.base, out, std, NOISE_SEED, cfg.queries, cfg.jobs, correlation_s
            )
        report = run_eval(cfg, "compass", data, [SWEEPLOC, ROBUST, WO_OPT])
        rows += variant_rows(report, {"compass_noise_deg": std})
    return rows


def correlated_compass_noise_sweep(cfg: Config) -> list[dict]:
    """Fig. 21 with noise correlated over NOISE_CORRELATION_S: white noise per reading is
    mostly averaged away by the pipeline's compass smoothing, this reaches the key frames."""
    return compass_noise_sweep(cfg, NOISE_CORRELATION_S)


def _derived(cfg: Config, suffix: str) -> Path:
    return cfg.cache / f"{cfg.base.name}-{suffix}"


def _base_size(cfg: Config) -> tuple[int, int]:
    entry = datasets.read_dataset(cfg.base)["queries"][0]
    truth = json.loads(datasets.query_paths(cfg.base, entry)["truth"].read_text())
    return tuple(truth["camera"]["size_px"])


def _only(report: dict, names: list[str]) -> dict:
    """The report restricted to some variants (one point of a one-eval sweep)."""
    keep = set(names)
    return {
        "variants": {n: v for n, v in report["variants"].items() if n in keep},
        "queries": {
            q: {n: r for n, r in rows.items() if n in keep} for q, rows in report["queries"].items()
        },
        "skipped_variants": [
            s for s in report.get("skipped_variants", []) if s["spec"].partition(":")[0] in keep
        ],
    }  # fmt: skip


# -- the experiments and their tables ---------------------------------------------------------


@dataclass(frozen=True)
class Experiment:
    name: str
    title: str
    sweep: Callable[[Config], list[dict]]
    point: str  # the row key of the swept parameter
    point_header: str
    columns: tuple[Column, ...]
    long: bool = False  # one line per (point, variant) instead of one per point


def _error_columns(*variants: tuple[str, str]) -> tuple[Column, ...]:
    return tuple(
        col
        for name, label in variants
        for col in (
            Column(f"{label} mean error (m)", name, "mean_error_m"),
            Column(f"{label} success", name, "success_rate"),
        )
    )


CDF_COLUMNS = (
    Column("queries", "", "queries"),
    Column("success", "", "success_rate"),
    Column("p50 (m)", "", "median_error_m"),
    Column("p80 (m)", "", "p80_error_m"),
    Column("p90 (m)", "", "p90_error_m"),
    Column("mean (m)", "", "mean_error_m"),
)

EXPERIMENTS = {
    e.name: e
    for e in (
        Experiment(
            "fig12", "Fig. 12: identification accuracy vs video resolution (food plaza)",
            resolution_sweep, "resolution", "resolution",
            (
                Column("SweepLoc (HMM)", "sweeploc", "identification_accuracy"),
                Column("w/o Seq-Id (argmax)", "wo-seq-id", "identification_accuracy"),
                Column("HMM, w/o Data-Aug", "noaug-hmm", "identification_accuracy"),
                Column("argmax, w/o Data-Aug", "noaug-argmax", "identification_accuracy"),
            ),
        ),
        Experiment(
            "fig13", "Fig. 13: error CDF of the compared schemes (food plaza)",
            fig13, "site", "site", CDF_COLUMNS, long=True,
        ),
        Experiment(
            "fig14", "Fig. 14: error CDF of the compared schemes (mall)",
            fig14, "site", "site", CDF_COLUMNS, long=True,
        ),
        Experiment(
            "fig15", "Fig. 15: error with and without pedestrians (food plaza)",
            pedestrian_sweep, "pedestrians", "pedestrians per clip", CDF_COLUMNS, long=True,
        ),
        Experiment(
            "fig16", "Fig. 16: key-frame precision and recall vs detector threshold delta",
            delta_sweep, "delta", "delta",
            (
                Column("key-frame precision", "sweeploc", "keyframe_precision"),
                Column("key-frame recall", "sweeploc", "keyframe_recall"),
                Column("identification (HMM)", "sweeploc", "identification_accuracy"),
            ),
        ),
        Experiment(
            "fig17", "Fig. 17: error and success rate vs detector threshold delta",
            delta_sweep, "delta", "delta",
            _error_columns(
                ("sweeploc", "SweepLoc"), ("wo-seq-id", "w/o Seq-Id"), ("robust", "robust")
            ),
        ),
        Experiment(
            "fig18", "Fig. 18: error and time vs video length (food plaza)",
            length_sweep, "length_s", "length (s)",
            _error_columns(("sweeploc", "SweepLoc"), ("robust", "robust"))
            + (
                Column("landmarks used", "sweeploc", "landmarks_used_mean"),
                Column("time per query (s, median)", "robust", "query_time_median_s"),
            ),
        ),
        Experiment(
            "fig19", "Fig. 19: error vs video resolution (food plaza)",
            resolution_sweep, "resolution", "resolution",
            _error_columns(("sweeploc", "SweepLoc"), ("robust", "robust"))
            + (Column("SweepLoc w/o Data-Aug mean error (m)", "noaug-hmm", "mean_error_m"),
               Column("w/o Data-Aug success", "noaug-hmm", "success_rate")),
        ),
        Experiment(
            "fig20", "Fig. 20: error vs landmark ratio (food plaza)",
            ratio_sweep, "landmark_ratio", "landmark ratio",
            (Column("landmarks in database", None, "database"),)
            + _error_columns(("sweeploc", "SweepLoc"), ("robust", "robust")),
        ),
        Experiment(
            "fig21", "Fig. 21: error vs compass noise std (food plaza)",
            compass_noise_sweep, "compass_noise_deg", "compass noise std (deg)",
            _error_columns(
                ("sweeploc", "SweepLoc (GA)"), ("robust", "robust"), ("wo-opt", "w/o Opt (mean)")
            ),
        ),
        Experiment(
            "fig21b", "Fig. 21 (b): error vs compass noise std, noise correlated over 0.5 s",
            correlated_compass_noise_sweep, "compass_noise_deg", "compass noise std (deg)",
            _error_columns(
                ("sweeploc", "SweepLoc (GA)"), ("robust", "robust"), ("wo-opt", "w/o Opt (mean)")
            ),
        ),
    )
}  # fmt: skip


def run_experiments(cfg: Config, names: list[str], command: str) -> dict[str, dict]:
    """Run the named experiments (a shared sweep once); save and return their records."""
    done: dict[Callable, tuple[list[dict], float]] = {}
    records = {}
    for name in names:
        experiment = EXPERIMENTS[name]
        shared = [n for n in names if EXPERIMENTS[n].sweep is experiment.sweep and n != name]
        if experiment.sweep not in done:
            started = time.perf_counter()
            cfg.evaluated.clear()
            rows = experiment.sweep(cfg)
            used = list(dict.fromkeys(cfg.evaluated))
            done[experiment.sweep] = (rows, time.perf_counter() - started, used)
        rows, wall_s, used = done[experiment.sweep]
        records[name] = {
            "name": name,
            "title": experiment.title,
            "command": command,
            "date": time.strftime("%Y-%m-%d"),
            "queries_per_point": cfg.queries,
            "datasets": used,
            "quick": cfg.quick,
            "wall_s": round(wall_s, 1),
            "shared_with": shared,
            "rows": rows,
        }
        cfg.results.mkdir(parents=True, exist_ok=True)
        (cfg.results / f"{name}.json").write_text(json.dumps(records[name], indent=1))
        print(section(records[name], experiment), flush=True)
    write_tables(cfg.results, EXPERIMENTS)
    return records


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", metavar="NAME", help="experiments (default: all)")
    parser.add_argument("--list", action="store_true", help="list the experiments and exit")
    parser.add_argument("--quick", action="store_true", help="3 queries, 2-3 points per sweep")
    parser.add_argument("--queries", type=int, help="queries per point (default 30, quick 3)")
    parser.add_argument("--jobs", type=int, default=2, help="eval --jobs (default 2)")
    parser.add_argument("--site-dir", type=Path, default=REPO / "site_packs")
    parser.add_argument("--stage", action="append", default=[], help="KIND=IMPL for every eval")
    parser.add_argument("--set", action="append", default=[], help="KIND.KEY=VALUE for every eval")
    args = parser.parse_args(argv)
    if args.list:
        for experiment in EXPERIMENTS.values():
            print(f"{experiment.name:<7} {experiment.title}")
        return 0
    unknown = [n for n in args.names if n not in EXPERIMENTS]
    if unknown:
        parser.error(
            f"unknown experiment {', '.join(unknown)}; choose from {', '.join(EXPERIMENTS)}"
        )
    eval_args = tuple(a for s in args.stage for a in ("--stage", s))
    eval_args += tuple(a for s in args.set for a in ("--set", s))
    cfg = Config(
        site_dir=args.site_dir,
        queries=args.queries or (3 if args.quick else 30),
        quick=args.quick,
        jobs=args.jobs,
        eval_args=eval_args,
    )
    names = args.names or list(EXPERIMENTS)
    command = shlex.join(["python", "benchmarks/paper_experiments.py", *(argv or sys.argv[1:])])
    run_experiments(cfg, names, command)
    return 0


if __name__ == "__main__":
    sys.exit(main())
