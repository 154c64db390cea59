"""How much drawing the cnn's training batches one ahead in a thread saves (issue 18).

    python benchmarks/cnn_prefetch.py --site site_packs/food_plaza --rounds 2

Trains the board locator (one epoch of 50 steps) and the crop classifier (two epochs) on the
site's built survey, with the batches drawn ahead (`core/prefetch.py`, as build-site does)
and in the same thread (as before), alternating, and prints each way's seconds and the
ratio. Both ways give the same losses, which is checked.

It trains as build-site does: OpenMP's idle threads wait passively (set before torch loads).
With spinning waits, torch's idle threads hold both cores and the drawing thread gains
nothing (a first version of this benchmark measured 1.03x that way).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as sitebuild/detectors.build_detector


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--site", type=Path, default=Path("site_packs/food_plaza"))
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()

    from sweeploc_cli.models.site import load_site
    from sweeploc_cli.sitebuild.tables import find_site_build
    from sweeploc_cli.vision import cnn_train
    from sweeploc_cli.vision.cnn_detector import DEFAULT_PARAMS
    from sweeploc_cli.vision.detector import NullProgress
    from sweeploc_cli.vision.survey_data import SurveyData

    site = load_site(args.site)
    folder, why = find_site_build(site)
    if folder is None:
        raise SystemExit(why)
    survey_folder = sorted(folder.glob("survey-*"))[-1]
    ids = [lm.id for lm in site.landmarks]
    survey = SurveyData.load(survey_folder, ids)
    params = {**DEFAULT_PARAMS, "locator_epochs": 1, "classifier_steps": 40}
    data = cnn_train.prepare_images(
        list(survey.images), params["reference_width"], params["work_width"]
    )
    ahead = cnn_train.prefetched

    def run(prefetch: bool) -> tuple[float, tuple]:
        cnn_train.prefetched = ahead if prefetch else (lambda items, depth=2: items)
        started = time.perf_counter()
        locator, locator_metrics = cnn_train.train_locator(data, params, NullProgress())
        _, classifier_metrics = cnn_train.train_classifier(
            data, [], len(ids), params, NullProgress()
        )
        seconds = time.perf_counter() - started
        return seconds, (locator_metrics, classifier_metrics)

    times: dict[bool, list[float]] = {True: [], False: []}
    results = {}
    for _ in range(args.rounds):
        for prefetch in (False, True):
            seconds, metrics = run(prefetch)
            times[prefetch].append(seconds)
            results[prefetch] = metrics
    cnn_train.prefetched = ahead
    assert results[True] == results[False], "the two ways trained differently"
    serial, prefetched = min(times[False]), min(times[True])
    print(f"site {site.name}: {len(survey.images)} photos, best of {args.rounds} rounds")
    print(f"  batches drawn in the same thread: {serial:.1f} s")
    print(f"  batches drawn one ahead:          {prefetched:.1f} s")
    print(f"  ratio: {prefetched / serial:.2f} (same losses)")


if __name__ == "__main__":
    main()
