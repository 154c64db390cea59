"""The two-level mall (issue 16): how often `locate` picks the right floor, and what not being
told the floor costs.

One data set of the mall's two levels in turn (`make-dataset site_packs/mall`, query i on
level i mod 2) goes through `eval` with the level chosen per query (every level run, the best
kept, level_choice.py). The same run keeps each level's own answer (the report rows'
`level_runs`), so the figures with the level given (`--level`) come from the very same stage
outputs, without a second run:

    level accuracy   localized queries whose chosen level is theirs (target >= 98%)
    success          localized share, level chosen vs level given
    median error     level chosen vs level given (target: within 10%), and over the queries
                     localized both ways (the same queries)
    time             per query, every level's stages vs its own level's

Run: `python benchmarks/levels.py [--queries 100] [--seed 165] [--jobs 2]` after
`sweeploc build-site site_packs/mall` (both levels). The data set is cached in
benchmarks/.cache/levels/.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
from pathlib import Path

import sweeploc_cli.api as sweeploc

REPO = Path(__file__).resolve().parent.parent
CACHE = REPO / "benchmarks" / ".cache" / "levels"
SITE = REPO / "site_packs" / "mall"


def dataset(queries: int, seed: int, jobs: int) -> Path:
    out = CACHE / f"mall-levels-{queries}-seed{seed}"
    if not (out / "dataset.json").is_file():
        command = [sys.executable, "-m", "sweeploc_cli", "make-dataset", str(SITE),
                   "--queries", str(queries), "--seed", str(seed), "--jobs", str(jobs),
                   "--out", str(out), "--force"]  # fmt: skip
        subprocess.run(command, check=True)
    return out


def median(values: list[float]) -> float | None:
    return statistics.median(values) if values else None


def summary(rows: list[dict]) -> dict:
    """The figures of one group of rows (one level's queries, or all)."""
    chosen = [r for r in rows if r["success"]]
    own = [r["level_runs"][r["true_level"]] for r in rows]
    both = [(r, o) for r, o in zip(rows, own, strict=True) if r["success"] and o["success"]]
    seconds = [sum(run["seconds"] or 0 for run in r["level_runs"].values()) for r in rows]
    own_seconds = [o["seconds"] or 0 for o in own]
    return {
        "queries": len(rows),
        "level_accuracy": sum(r["level_correct"] for r in chosen) / len(chosen) if chosen else None,
        "success_chosen": len(chosen) / len(rows),
        "success_given": sum(o["success"] for o in own) / len(rows),
        "median_chosen_m": median([r["error_m"] for r in chosen]),
        "median_given_m": median([o["error_m"] for o in own if o["success"]]),
        "median_both_chosen_m": median([r["error_m"] for r, _ in both]),
        "median_both_given_m": median([o["error_m"] for _, o in both]),
        "seconds_chosen": median(seconds),
        "seconds_given": median(own_seconds),
        "wrong_level": [r["query"] for r in chosen if not r["level_correct"]],
        "confident_wrong": [
            r["query"] for r in chosen if not r["level_correct"] and r["level_confidence"] > 0.9
        ],  # fmt: skip
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--queries", type=int, default=100)
    parser.add_argument("--seed", type=int, default=165)
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args(argv)
    data = dataset(args.queries, args.seed, args.jobs)
    report = sweeploc.evaluate(
        data, SITE, jobs=args.jobs, report_dir=CACHE / f"eval-{data.name}", plots="none"
    )
    rows = [q["default"] for q in report["queries"].values() if q["default"].get("error") is None]
    groups = {"all": rows}
    for level in sorted({r["true_level"] for r in rows}):
        groups[f"level {level}"] = [r for r in rows if r["true_level"] == level]
    print(f"{data.name}: {len(rows)} queries on {SITE.name}, level chosen per query vs given")
    header = ("group", "n", "level ok", "success chosen/given", "median chosen/given m",
              "same queries m", "s/query chosen/given")  # fmt: skip
    print("  ".join(f"{h:>14s}" for h in header))
    for name, group in groups.items():
        s = summary(group)
        cells = (
            name, str(s["queries"]), f"{s['level_accuracy']:.1%}",
            f"{s['success_chosen']:.0%} / {s['success_given']:.0%}",
            f"{s['median_chosen_m']:.2f} / {s['median_given_m']:.2f}",
            f"{s['median_both_chosen_m']:.2f} / {s['median_both_given_m']:.2f}",
            f"{s['seconds_chosen']:.2f} / {s['seconds_given']:.2f}",
        )  # fmt: skip
        print("  ".join(f"{c:>14s}" for c in cells))
        if s["wrong_level"]:
            print(f"    wrong level: {', '.join(s['wrong_level'])} (confident > 0.9: "
                  f"{', '.join(s['confident_wrong']) or 'none'})")  # fmt: skip
    s = summary(rows)
    ratio = s["median_chosen_m"] / s["median_given_m"]
    print(
        f"target: level accuracy >= 98%: {s['level_accuracy']:.1%}; median within 10% of "
        f"the level given: {ratio:.2f}x ({'met' if abs(ratio - 1) <= 0.1 else 'missed'})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
