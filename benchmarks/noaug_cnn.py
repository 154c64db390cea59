"""Fig. 12's "w/o Data-Aug" detector: the site's cnn trained once with every augmentation off."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def noaug_weights(cfg) -> Path:
    """cnn.pt of `cfg.site`'s cnn trained with every augmentation off, into `cfg.out`/cnn-noaug;
    trained on first use (`cfg` is paper_experiments.Config)."""
    folder = cfg.out / "cnn-noaug"
    weights = folder / "cnn.pt"
    if weights.is_file() and (folder / "training.json").is_file():
        return weights
    # spinning torch threads collapse when other jobs share the cores; set before torch loads
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import shutil
    import tempfile

    from sweeploc_cli.models.site import load_site
    from sweeploc_cli.sitebuild.tables import load_site_build
    from sweeploc_cli.vision import cnn_detector
    from sweeploc_cli.vision.survey_data import SurveyData

    site = load_site(cfg.site)
    survey = SurveyData.load(
        _survey_folder(site, load_site_build(site)), [lm.id for lm in site.landmarks]
    )
    cfg.log(f"training the cnn without augmentation into {folder} (7-13 min)")
    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".partial-cnn-noaug-", dir=folder.parent))
    os.chmod(staging, 0o755)  # mkdtemp makes it private
    started = time.perf_counter()
    try:
        metrics = cnn_detector.build(site, survey, staging, {"augment": False}, _Progress(cfg.log))
        record = {"params": {"augment": False}, "survey": str(survey.folder), "metrics": metrics}
        (staging / "training.json").write_text(json.dumps(record, indent=1))
        if folder.exists():
            shutil.rmtree(folder)
        os.replace(staging, folder)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    cfg.log(f"trained in {time.perf_counter() - started:.0f} s")
    return weights


def _survey_folder(site, build) -> Path:
    from sweeploc_cli.sitebuild.detectors import current_detector

    recorded = Path(current_detector(site, build, "cnn").manifest["survey"])
    return recorded if recorded.is_absolute() else REPO / recorded


class _Progress:
    """The detector build's progress reporter, as log lines (one per epoch)."""

    def __init__(self, log):
        self.log = log

    def task(self, description: str, total: int):
        return lambda n=1, info="": info and self.log(f"{description}: {info}")
