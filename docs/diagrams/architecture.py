"""Draw the two pictures of docs/architecture.md: the layers, and one query's data flow.

    .venv/bin/python docs/diagrams/architecture.py     # writes docs/architecture-*.png

Drawn with matplotlib (already a dependency) so the pictures are regenerated, never hand-edited.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

OUT = Path(__file__).resolve().parent.parent

# (row from the top, label, what it holds, colour); each row may import only the rows below.
LAYERS = [
    (0, "cli/", "click commands: parse, call the API (or serve), print", "#f4cccc"),
    (1, "serve/", "the web server and the phone page, over the API", "#f9d9e0"),
    (2, "api.py", "open_site, Site.locate, build_site, evaluate", "#fce5cd"),
    (3, "evaluate/", "data sets, metrics, the resumable runner, report.json", "#fff2cc"),
    (
        4,
        "site_runtime.py  query.py",
        "a site opened (level_choice.py: its levels); a query's inputs",
        "#d9ead3",
    ),
    (
        5,
        "stagekit/  baselines/",
        "shared code of the stage plugins (Locator, detect base)",
        "#d0e0e3",
    ),
    (
        6,
        "sitebuild/  importers/",
        "build-site: tables, survey, detectors; import-site: plans to site.json",
        "#cfe2f3",
    ),
    (7, "vision/  sim/", "detectors and trackers; the renderer (survey, sweeps)", "#d9d2e9"),
    (8, "core/", "Stage contract, registry, pipeline, product store, context", "#ead1dc"),
    (
        9,
        "models/  geometry/",
        "site, compass, video, hmm; triangulation, visibility, camera",
        "#eeeeee",
    ),
]
PLUGINS = ("plugins/ (sweeploc_plugins)", "one module per stage,\nregistered by entry point")


def layers_picture(path: Path) -> None:
    fig, ax = plt.subplots(figsize=(10, 8.0), dpi=110)
    ax.set_xlim(0, 10)
    ax.set_ylim(-0.6, len(LAYERS) + 0.2)
    ax.axis("off")
    for row, label, text, colour in LAYERS:
        y = len(LAYERS) - 1 - row
        ax.add_patch(
            FancyBboxPatch(
                (0.2, y + 0.1), 7.0, 0.8, boxstyle="round,pad=0.02", fc=colour, ec="#555"
            )
        )
        ax.text(
            0.4, y + 0.5, label, va="center", fontsize=11, fontweight="bold", family="monospace"
        )
        ax.text(3.3, y + 0.5, text, va="center", fontsize=9)
    ax.add_patch(
        FancyBboxPatch(
            (7.6, 2.1), 2.2, 4.8, boxstyle="round,pad=0.02", fc="#fff", ec="#555", ls="--"
        )
    )
    ax.text(8.7, 5.4, PLUGINS[0], ha="center", fontsize=9, fontweight="bold", family="monospace")
    ax.text(8.7, 4.5, PLUGINS[1], ha="center", fontsize=9)
    ax.text(8.7, 3.1, "imports core/,\nstagekit/, vision/,\nbaselines/", ha="center", fontsize=8)
    ax.add_patch(FancyArrowPatch((7.35, 9.5), (7.35, 0.5), arrowstyle="-|>", mutation_scale=18))
    ax.text(7.45, 0.2, "imports point down", fontsize=8, ha="left")
    ax.text(
        0.2,
        -0.45,
        "errors.py sits under everything. tests/test_architecture.py checks every runtime import.",
        fontsize=8,
        color="#333",
    )
    ax.set_title("SweepLoc: layers (each may import only the layers below it)", fontsize=12)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


FLOW = [
    (
        "detect",
        "RUN/detect/<impl>-<key8>/\ndetect.json + .npz",
        "boxes, scores,\nP(landmark | box)",
    ),
    ("track", "RUN/track/.../\ntrack.json + .npz", "ROI sequences\n(KCF both ways)"),
    (
        "identify",
        "RUN/identify/.../\nidentify.json + .npz",
        "key frame, bearing,\neta per sequence",
    ),
    ("filter", "RUN/filter/.../\nfilter.json (+ .npz)", "landmark sequence\n(HMM + Viterbi)"),
    (
        "locate",
        "RUN/locate/.../locate.json\nRUN/location.json",
        "x, y, uncertainty,\ncompass errors",
    ),
]


CACHE_NOTE = (
    "Each artifact is keyed by sha256(kind, impl, version, conf, upstream keys, input digests),\n"
    "written to a staging folder with its manifest last and renamed into place (core/store.py);\n"
    "a stage whose key matches is read back instead of run, so any stage can be swapped and "
    "rerun alone."
)


def query_picture(path: Path) -> None:
    fig, ax = plt.subplots(figsize=(12, 5), dpi=110)
    ax.set_xlim(0, 12)
    ax.set_ylim(0, 5)
    ax.axis("off")
    inputs = [("video.mp4", 4.2), ("compass.csv", 3.4), ("SITE + SITE/build/", 2.6)]
    for label, y in inputs:
        ax.add_patch(FancyBboxPatch((0.1, y - 0.3), 1.7, 0.6, boxstyle="round,pad=0.02", fc="#eee"))
        ax.text(0.95, y, label, ha="center", va="center", fontsize=8, family="monospace")
    ax.text(
        0.95,
        1.75,
        "open_site() loads\nthe site, its build\nand (once) the\ndetectors",
        ha="center",
        fontsize=7,
    )
    x0, step = 2.3, 1.95
    for n, (kind, artifact, holds) in enumerate(FLOW):
        x = x0 + n * step
        ax.add_patch(
            FancyBboxPatch((x, 3.0), 1.5, 1.0, boxstyle="round,pad=0.03", fc="#cfe2f3", ec="#555")
        )
        ax.text(x + 0.75, 3.65, kind, ha="center", fontsize=11, fontweight="bold")
        ax.text(x + 0.75, 3.25, holds, ha="center", va="center", fontsize=7)
        ax.add_patch(
            FancyBboxPatch(
                (x - 0.1, 1.1), 1.7, 1.0, boxstyle="round,pad=0.02", fc="#fff2cc", ec="#999"
            )
        )
        ax.text(x + 0.75, 1.6, artifact, ha="center", va="center", fontsize=6.5, family="monospace")
        ax.add_patch(
            FancyArrowPatch((x + 0.75, 3.0), (x + 0.75, 2.12), arrowstyle="-|>", mutation_scale=12)
        )
        if n + 1 < len(FLOW):
            ax.add_patch(
                FancyArrowPatch(
                    (x + 1.5, 3.5), (x + step, 3.5), arrowstyle="-|>", mutation_scale=14
                )
            )
    ax.add_patch(FancyArrowPatch((1.8, 3.5), (x0, 3.5), arrowstyle="-|>", mutation_scale=14))
    ax.text(6.0, 0.45, CACHE_NOTE, ha="center", fontsize=8)
    ax.set_title("One query: `sweeploc locate` = Site.locate(video, compass)", fontsize=12)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


if __name__ == "__main__":
    layers_picture(OUT / "architecture-layers.png")
    query_picture(OUT / "architecture-query.png")
    print(f"wrote {OUT / 'architecture-layers.png'} and {OUT / 'architecture-query.png'}")
