"""Fuzz every input parser (issue 12): many generated inputs each, and count the ones that get
neither a parsed value nor the project's one-line input error.

Run: `python benchmarks/parser_fuzz.py [--examples N] [--only TEXT ...] [--seed S]
[--shrink-budget M] [--no-cli]` (`--only=--at` for a name that starts with a dash). Runs the
properties of tests/parser_strategies.py, which tests/test_parser_properties.py runs at a CI
size, N examples each (default 10,000), with every input, the known bugs' included. Prints a
table (parser, examples run, how many parsed, failures, seconds, the slowest example), then
each distinct failure (the exception and the innermost project frame it came from, how many
examples, a minimal input found by hypothesis.find within M examples, else the shortest seen,
and the entry of parser_strategies.KNOWN_BUGS it matches); exits 1 if any example failed.
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(REPO / "tests")]

import parser_strategies as ps  # noqa: E402
from hypothesis import HealthCheck, Phase, find, given, seed, settings  # noqa: E402
from hypothesis.errors import NoSuchExample  # noqa: E402

SHOWN_CHARS = 400  # of an input, in the failure list
SLOW_S = 1.0  # a parser's slowest example is shown when it took longer than this


@dataclass
class Failure:
    count: int
    example: object
    shown: str
    message: str


@dataclass
class Result:
    name: str
    examples: int = 0
    parsed: int = 0  # inputs the parser accepted (the rest were refused, or failed)
    failed: int = 0
    seconds: float = 0.0
    slowest_s: float = 0.0
    slowest: str = ""  # that example
    failures: dict[tuple[str, str], Failure] = field(default_factory=dict)

    def record(self, example, exc: BaseException) -> None:
        self.failed += 1
        key = signature(exc)
        shown = ps.describe(example, SHOWN_CHARS)
        known = self.failures.get(key)
        if known is None:
            self.failures[key] = Failure(1, example, shown, _message(exc))
            return
        known.count += 1
        if len(shown) < len(known.shown):
            known.example, known.shown = example, shown
            known.message = _message(exc)


def _message(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}"
    return text if len(text) <= SHOWN_CHARS else f"{text[:SHOWN_CHARS]}..."


def signature(exc: BaseException) -> tuple[str, str]:
    """What tells two failures apart: the exception's type and where the project raised it."""
    return type(exc).__name__, getattr(exc, "where", None) or _where(exc)


def _where(exc: BaseException) -> str:
    """The innermost frame of the project's code in the traceback (file:line function)."""
    frames = traceback.extract_tb(exc.__traceback__)
    ours = [
        f for f in frames if "/sweeploc_cli/" in f.filename or "/plugins/" in f.filename
    ] or frames
    f = ours[-1]
    path = f.filename.replace("\\", "/")
    short = (
        "sweeploc_cli/" + path.split("/sweeploc_cli/")[-1]
        if "/sweeploc_cli/" in path
        else Path(path).name
    )
    return f"{short}:{f.lineno} {f.name}"


def fuzz(prop: ps.ParserProperty, examples: int, ws: ps.Workspace, seed_value: int) -> Result:
    result = Result(prop.name)

    @seed(seed_value)
    @settings(
        max_examples=examples,
        deadline=None,
        database=None,
        derandomize=False,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(prop.strategy)
    def one(example):
        result.examples += 1
        started = time.perf_counter()
        try:
            result.parsed += ps.check(prop, example, ws) == "parsed"
        except Exception as exc:  # noqa: BLE001 - every failure is counted, none stops the run
            result.record(example, exc)
        seconds = time.perf_counter() - started
        if seconds > result.slowest_s and result.examples > 1:  # the first one imports
            result.slowest_s, result.slowest = seconds, ps.describe(example, SHOWN_CHARS)

    started = time.perf_counter()
    one()
    result.seconds = time.perf_counter() - started
    return result


def shrink(prop: ps.ParserProperty, key, ws: ps.Workspace, budget: int, seed_value: int):
    """A minimal input failing with signature `key` (hypothesis.find), or None if the search
    does not meet one within `budget` examples."""

    def fails_so(example) -> bool:
        try:
            ps.check(prop, example, ws)
        except Exception as exc:  # noqa: BLE001
            return signature(exc) == key
        return False

    config = settings(
        max_examples=budget,
        deadline=None,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    try:
        return find(prop.strategy, fails_so, settings=config, random=random.Random(seed_value))
    except NoSuchExample:
        return None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=10_000, help="per parser")
    parser.add_argument(
        "--only",
        action="append",
        metavar="TEXT",
        help="run the parsers whose name contains TEXT (repeatable; --only=--at for a dash)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-cli", action="store_true", help="skip the in-process CLI runs")
    parser.add_argument(
        "--shrink-budget",
        type=int,
        default=2000,
        help="examples to search for a minimal input per distinct failure (0: show the shortest)",
    )
    args = parser.parse_args(argv)
    everything = ps.PROPERTIES + (() if args.no_cli else ps.CLI_PROPERTIES)
    chosen = [p for p in everything if not args.only or any(t in p.name for t in args.only)]
    if not chosen:
        parser.error(f"no parser matches {args.only}; the parsers: {', '.join(ps.BY_NAME)}")
    results = []
    with tempfile.TemporaryDirectory(prefix="parser-fuzz-") as tmp:
        ws = ps.Workspace(Path(tmp))
        for prop in chosen:
            print(f"{prop.name}: {args.examples} examples ...", file=sys.stderr, flush=True)
            results.append(fuzz(prop, args.examples, ws, args.seed))
        minimal = {}
        if args.shrink_budget > 0:
            for prop, r in zip(chosen, results, strict=True):
                for key in r.failures:
                    print(f"{prop.name}: shrinking {key[0]} ...", file=sys.stderr, flush=True)
                    found = shrink(prop, key, ws, args.shrink_budget, args.seed)
                    if found is not None:
                        minimal[(prop.name, key)] = ps.describe(found, SHOWN_CHARS)
    print(f"\nparser fuzz: seed {args.seed}, up to {args.examples} examples per parser\n")
    print(
        f"{'parser':<32} {'examples':>9} {'parsed':>7} {'failures':>9} {'seconds':>8} "
        f"{'ms/example':>10} {'slowest s':>9}"
    )
    for r in results:
        print(
            f"{r.name:<32} {r.examples:>9} {r.parsed:>7} {r.failed:>9} {r.seconds:>8.1f} "
            f"{1000 * r.seconds / max(1, r.examples):>10.1f} {r.slowest_s:>9.2f}"
        )
    total = sum(r.failed for r in results)
    print(
        f"{'total':<32} {sum(r.examples for r in results):>9} "
        f"{sum(r.parsed for r in results):>7} {total:>9} {sum(r.seconds for r in results):>8.1f}"
    )
    for r in results:
        if r.slowest_s > SLOW_S:
            print(f"\n[{r.name}] slowest example, {r.slowest_s:.2f} s: {r.slowest}")
    for r in results:
        for key, failure in sorted(r.failures.items(), key=lambda kv: -kv[1].count):
            known = [
                bug.name
                for bug in ps.KNOWN_BUGS
                if r.name in bug.parsers and bug.matches(failure.example)
            ]
            if not known and r.name in ps.UNFILTERABLE:
                known = [ps.UNFILTERABLE[r.name]]
            tag = f" (known bug {', '.join(known)})" if known else ""
            print(f"\n[{r.name}] {key[0]} at {key[1]}: {failure.count} example(s){tag}")
            print(f"  {failure.message}")
            if (r.name, key) in minimal:
                print(f"  minimal input: {minimal[(r.name, key)]}")
            else:
                print(f"  shortest input: {failure.shown}")
    return 1 if total else 0


if __name__ == "__main__":
    sys.exit(main())
