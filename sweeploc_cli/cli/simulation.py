"""Commands of the simulator: simulate, make-dataset, survey."""

from __future__ import annotations

from pathlib import Path

import click
from rich.table import Table

from sweeploc_cli.cli.common import (
    AT,
    FINITE,
    SIZE,
    FiniteFloat,
    emit_json,
    level_option,
    load_site_or_fail,
    progress_bar,
    stdout,
)


def register(cli: click.Group) -> None:
    cli.add_command(simulate)
    cli.add_command(make_dataset_cmd)
    cli.add_command(survey)


def sim_options(func):
    """The simulation flags shared by `simulate` and `make-dataset`."""
    options = [
        click.option("--start-deg", type=FINITE, help="Heading at the start (default random)."),
        click.option("--sweep-deg", type=FINITE, help="Total turn, degrees (default 120-360)."),
        click.option("--direction", type=click.Choice(["cw", "ccw"]), help="Default random."),
        click.option("--duration-s", type=FINITE, help="Clip length (default 6-8 s)."),
        click.option("--fps", type=FINITE, default=30.0, show_default=True),
        click.option("--size", type=SIZE, help="Frame size WxH (default the site's camera)."),
        click.option("--fov-deg", type=FINITE, help="Horizontal field of view (default site's)."),
        click.option(
            "--compass-bias-deg",
            type=FINITE,
            default=8.0,
            show_default=True,
            help="Std of the per-clip constant compass bias.",
        ),
        click.option(
            "--compass-noise-deg",
            type=FINITE,
            default=3.0,
            show_default=True,
            help="Std of the compass white noise.",
        ),
        click.option("--pedestrians", type=int, default=3, show_default=True),
        click.option(
            "--exposure-s",
            type=FINITE,
            default=1 / 60,
            show_default=True,
            help="Exposure time; sets motion blur (0 disables it).",
        ),
        click.option(
            "--arm-radius-m",
            type=FINITE,
            default=0.3,
            show_default=True,
            help="How far in front of the turning axis the phone is held.",
        ),
    ]
    for option in reversed(options):
        func = option(func)
    return func


def format_options(func):
    """How `simulate` and `make-dataset` write a clip: SweepLoc's files or a phone app's."""
    func = click.option(
        "--video-delay-s",
        type=FiniteFloat(0, 10),
        default=0.695,
        show_default=True,
        help="Sensor Logger: how long after the session the video starts.",
    )(func)
    func = click.option(
        "--timed-metadata/--no-timed-metadata",
        default=True,
        show_default=True,
        help="Sensor Logger: store each frame's epoch in the video, as the app does since "
        "2026 (--no-timed-metadata: as older versions, aligned by the file name only).",
    )(func)
    return click.option(
        "--format",
        "fmt",
        type=click.Choice(["simple", "sensorlogger", "sensorlogger-zip", "opencamera"]),
        default="simple",
        show_default=True,
        help="Write each clip as SweepLoc's files, a Sensor Logger export (folder or zip), or "
        "an OpenCamera Sensors recording (docs/recordings.md).",
    )(func)


def _sim_params(kwargs, **extra):
    from sweeploc_cli.sim.clip import SimParams

    keys = (
        "start_deg",
        "sweep_deg",
        "direction",
        "duration_s",
        "fps",
        "size",
        "fov_deg",
        "compass_bias_deg",
        "compass_noise_deg",
        "pedestrians",
        "exposure_s",
        "arm_radius_m",
    )
    return SimParams(**{k: kwargs[k] for k in keys}, **extra)


@click.command()
@click.argument("site", type=click.Path(path_type=Path))
@click.option(
    "--out",
    "out",
    type=click.Path(path_type=Path),
    required=True,
    help="Folder for video.mp4, compass.csv and truth.json.",
)
@click.option("--at", type=AT, help="Standing position X,Y in metres (default random).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@sim_options
@format_options
@click.option("--force", is_flag=True, help="Replace a clip already in --out.")
@level_option("The level of a site with several levels to render on.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def simulate(
    site, out, at, seed, fmt, video_delay_s, timed_metadata, force, level, as_json, **kwargs
) -> None:
    """Render one sweep video with its compass log and ground truth."""
    from sweeploc_cli.sim.clip import (
        check_position,
        refuse_existing_clip,
        simulate_clip,
        sweep_clearance_m,
    )
    from sweeploc_cli.sim.phone_exports import ExportOptions, simulate_recording

    loaded = load_site_or_fail(site, level)
    params = _sim_params(kwargs, at=at, seed=seed)
    params.validate()
    # before the progress bar starts, so a bad --at or a taken --out is a single line
    if at is not None:
        check_position(loaded, at, sweep_clearance_m(params))
    if not force:
        refuse_existing_clip(out)
    with progress_bar() as progress:
        task = progress.add_task("rendering", total=None)

        def advance(k):
            progress.advance(task, k)

        if fmt == "simple":
            truth = simulate_clip(loaded, params, out, progress=advance, force=force)
        else:
            export = ExportOptions(video_delay_s, timed_metadata)
            truth = simulate_recording(loaded, params, out, fmt, export, advance, force)
    summary = _clip_summary(loaded, truth, out)
    if as_json:
        emit_json(summary)
    else:
        _print_clip_summary(summary)


def _clip_summary(site, truth, out: Path) -> dict:
    names = {lm.id: lm.name for lm in site.landmarks}
    seen = sorted({b["landmark"] for f in truth["frames"] for b in f["landmarks"]})
    return {
        "out": str(out),
        "files": [*truth["recording"]["files"], "truth.json"]
        if truth.get("recording")
        else ["video.mp4", "compass.csv", "truth.json"],
        "site": truth["site"]["name"],
        "position_xy_m": truth["position_xy_m"],
        "frames": truth["frame_count"],
        "size_px": truth["camera"]["size_px"],
        "fps": truth["fps"],
        "duration_s": truth["duration_s"],
        "sweep": {k: truth["sweep"][k] for k in ("start_deg", "sweep_deg", "direction")},
        "compass_bias_deg": truth["compass"]["bias_deg"],
        "compass_mean_error_deg": truth["compass"]["mean_error_deg"],
        "pedestrians": len(truth["pedestrians"]),
        "landmark_sequence": [
            {**e, "name": names.get(e["landmark"], "")} for e in truth["landmark_sequence"]
        ],
        "landmarks_in_view": seen,
    }


def _print_clip_summary(s: dict) -> None:
    sweep = s["sweep"]
    stdout.print(
        f"[bold]{s['site']}[/]: sweep at ({s['position_xy_m'][0]:.2f}, {s['position_xy_m'][1]:.2f})"
        f" m, {s['frames']} frames {s['size_px'][0]}x{s['size_px'][1]} at {s['fps']:g} fps "
        f"({s['duration_s']:.2f} s), turning {sweep['direction']} {sweep['sweep_deg']:.0f} deg "
        f"from {sweep['start_deg'] % 360:.0f} deg"
    )
    stdout.print(
        f"compass bias {s['compass_bias_deg']:+.1f} deg (mean error "
        f"{s['compass_mean_error_deg']:+.1f} deg), {s['pedestrians']} pedestrians"
    )
    table = Table(title="landmarks crossing the image centre")
    for col in ("#", "frame", "t (s)", "id", "name"):
        table.add_column(col)
    for i, e in enumerate(s["landmark_sequence"], 1):
        table.add_row(str(i), str(e["frame"]), f"{e['t_s']:.2f}", e["landmark"], e["name"])
    stdout.print(table)
    stdout.print(
        f"{len(s['landmarks_in_view'])} landmarks appear in some frame; "
        f"wrote {', '.join(s['files'])} to {s['out']}"
    )


@click.command("make-dataset")
@click.argument("site", type=click.Path(path_type=Path))
@click.option("--queries", type=click.IntRange(min=1), default=10, show_default=True)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--out", "out", type=click.Path(path_type=Path), required=True)
@sim_options
@format_options
@click.option(
    "--jobs",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Clips rendered in parallel, each in its own process.",
)
@click.option(
    "--scheduler",
    metavar="tcp://HOST:PORT",
    help="Render the clips on this Dask cluster's workers (docs/scale.md).",
)
@click.option("--force", is_flag=True, help="Replace a data set already in --out.")
@level_option("Render on this level (default: a site's levels in turn, query by query).")
@click.option("--json", "as_json", is_flag=True, help="Print dataset.json's content.")
def make_dataset_cmd(
    site, queries, seed, out, fmt, video_delay_s, timed_metadata, jobs, scheduler, force,
    level, as_json, **kwargs,
) -> None:  # fmt: skip
    """Simulate QUERIES sweeps spread over the site, listed in OUT/dataset.json."""
    from sweeploc_cli.models.levels import level_folders, read_levels
    from sweeploc_cli.sim.dataset_writer import make_dataset, refuse_existing_dataset
    from sweeploc_cli.sim.phone_exports import ExportOptions

    levels = read_levels(site)
    loaded = (
        load_site_or_fail(site)
        if levels is None
        else [(lv.id, load_site_or_fail(folder)) for lv, folder in level_folders(site, level)]
    )
    params = _sim_params(kwargs)
    params.validate()
    if not force:  # before the progress bar starts: a single line
        refuse_existing_dataset(out)
    with progress_bar() as progress:
        task = progress.add_task(f"{queries} queries", total=queries)
        dataset = make_dataset(
            loaded,
            out,
            queries,
            seed,
            params,
            progress=lambda k: progress.advance(task, k),
            force=force,
            fmt=fmt,
            export=ExportOptions(video_delay_s, timed_metadata),
            jobs=jobs,
            scheduler=scheduler,
            venue_name=None if levels is None else levels.name,
        )
    if as_json:
        emit_json(dataset)
    else:
        total = sum(q["landmarks_in_sequence"] for q in dataset["queries"])
        stdout.print(
            f"wrote {len(dataset['queries'])} queries to {out} ({total} landmark "
            f"crossings in all); list in {Path(out) / 'dataset.json'}"
        )


@click.command()
@click.argument("site", type=click.Path(path_type=Path))
@click.option("--per-landmark", type=click.IntRange(min=1), default=15, show_default=True)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("--size", type=SIZE, help="Photo size WxH (default the site's camera).")
@click.option("--out", "out", type=click.Path(path_type=Path), required=True)
@level_option("The level of a site with several levels to photograph.")
@click.option(
    "--jobs",
    type=click.IntRange(1, 256),
    help="Processes rendering photos (default: every core for 600 photos or more); the "
    "photos are the same whatever the count.",
)
@click.option("--json", "as_json", is_flag=True, help="Print a summary as JSON.")
def survey(site, per_landmark, seed, size, out, level, jobs, as_json) -> None:
    """Render survey photos of every landmark with COCO box annotations."""
    from sweeploc_cli.sim.survey import survey_site

    loaded = load_site_or_fail(site, level)
    if size is not None and min(size) < 16:
        raise click.BadParameter(
            "frames must be at least 16 pixels on each side", param_hint="--size"
        )
    total = per_landmark * len(loaded.landmarks)
    with progress_bar() as progress:
        task = progress.add_task("survey photos", total=total)
        coco = survey_site(
            loaded,
            out,
            per_landmark,
            seed,
            size,
            progress=lambda k: progress.advance(task, k),
            jobs=jobs,
        )
    summary = {
        "out": str(out),
        "images": len(coco["images"]),
        "annotations": len(coco["annotations"]),
        "categories": len(coco["categories"]),
    }
    if as_json:
        emit_json(summary)
    else:
        stdout.print(
            f"wrote {summary['images']} photos with {summary['annotations']} boxes of "
            f"{summary['categories']} landmarks to {out} (annotations.json, COCO)"
        )
