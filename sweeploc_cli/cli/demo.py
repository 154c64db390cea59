"""`sweeploc demo` (`make demo`): build the bundled food plaza, render a sweep, localize it."""

from __future__ import annotations

import math
import secrets
import shutil
import time
from pathlib import Path

import click

from sweeploc_cli.cli.common import load_site_or_fail, open_site_or_fail, progress_bar, stdout
from sweeploc_cli.cli.pipeline import landmarks_table


def register(cli: click.Group) -> None:
    cli.add_command(demo_cmd)


@click.command("demo")
@click.option(
    "--site",
    type=click.Path(path_type=Path),
    default=Path("food_plaza"),
    show_default="the bundled food plaza",
)
@click.option("--seed", type=click.IntRange(min=0), help="Sweep seed (default random; printed).")
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    default=Path("demo-out"),
    show_default=True,
    help="Folder for the sweep, its run folder and plan.png.",
)
def demo_cmd(site: Path, seed: int | None, out: Path) -> None:
    """Build SITE if needed, render one sweep at a random spot, localize it, and plot it."""
    import numpy as np

    from sweeploc_cli.cli.pipeline import localizing_bar
    from sweeploc_cli.cli.sites import build_if_needed
    from sweeploc_cli.core.files import ensure_writable_dir
    from sweeploc_cli.core.registry import stage_registry
    from sweeploc_cli.sim.clip import SimParams, simulate_clip, sweep_clearance_m
    from sweeploc_cli.sim.dataset_writer import spread_positions

    started = time.perf_counter()
    loaded = load_site_or_fail(site)
    out = ensure_writable_dir(out)
    registry = stage_registry()
    build_if_needed(site, (), registry)  # cached: only the first demo pays for the build
    seed = secrets.randbelow(1_000_000) if seed is None else seed
    params = SimParams(seed=seed)
    xy = spread_positions(loaded, 1, np.random.default_rng(seed), sweep_clearance_m(params))[0]
    params = SimParams(at=(float(xy[0]), float(xy[1])), seed=seed)
    sweep = out / "sweep"
    with progress_bar() as bar:
        task = bar.add_task("rendering the sweep", total=None)
        truth = simulate_clip(
            loaded, params, sweep, progress=lambda k: bar.advance(task, k), force=True
        )  # demo-out/sweep is the demo's own: each demo replaces the last
    run_folder = out / "sweep.sweeploc"
    shutil.rmtree(run_folder, ignore_errors=True)  # a new sweep: nothing to reuse
    opened = open_site_or_fail(site, registry)
    with localizing_bar(5) as tell:
        result = opened.locate(
            sweep / "video.mp4", sweep / "compass.csv", work=run_folder, progress=tell
        )
    plan = out / "plan.png"
    opened.plot(result, plan)
    _print_demo(loaded, seed, truth, result, plan, time.perf_counter() - started)


def _print_demo(site, seed, truth, result, plan: Path, elapsed_s: float) -> None:
    location = result.as_dict()
    stdout.print(
        f"[bold]{site.name}[/]: sweep (seed {seed}) of {truth['duration_s']:.1f} s, "
        f"{truth['sweep']['sweep_deg']:.0f} deg {truth['sweep']['direction']}"
    )
    in_view = {board["landmark"] for frame in truth["frames"] for board in frame["landmarks"]}
    stdout.print(landmarks_table(site, location, in_view))
    tx, ty = truth["position_xy_m"]
    stdout.print(f"truth     ({tx:.2f}, {ty:.2f}) m")
    if location.get("success"):
        x, y = location["xy_m"]
        error = math.dist((x, y), (tx, ty))
        stdout.print(f"estimate  ({x:.2f}, {y:.2f}) m: error [bold]{error:.2f} m[/]")
    else:
        stdout.print(f"estimate  none: {location.get('reason')}")
    timings = ", ".join(f"{k} {s:.2f}" for k, s in result.timings_s.items() if k != "total")
    stdout.print(f"stages (s): {timings}; demo took {elapsed_s:.1f} s; floor plan: {plan}")
