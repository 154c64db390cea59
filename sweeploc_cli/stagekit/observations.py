"""OBS.json for `sweeploc triangulate`: landmark observations from the user's own recogniser.

    {"observations": [{"landmark": "fp03", "bearing_deg": 41.5, "t_s": 0.8},
                      {"landmark": {"probs": {"fp07": 0.7, "fp08": 0.3}}, "bearing_deg": 95.0}]}

Each becomes one row of an identify artifact, so filter and locate run on it unchanged.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from sweeploc_cli.core.stage import Artifact
from sweeploc_cli.errors import InputError
from sweeploc_cli.json_reader import JsonFileError, read_json_file

# A plain landmark id is trusted this much; the rest is spread so the HMM can still object.
HARD_ID_PROBABILITY = 0.95
# A sweep meets tens of landmarks; the HMM's work grows with observations x landmarks^2.
MAX_OBSERVATIONS = 500


def read_observations(path: Path, landmark_ids: list[str]) -> Artifact:
    try:
        raw = read_json_file(path, encoding="utf-8-sig")
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
    except JsonFileError as exc:
        raise InputError(f"{path} {exc}") from None
    except ValueError as exc:
        raise InputError(f"{path} is not valid JSON: {exc}") from None
    items = raw.get("observations") if isinstance(raw, dict) else None
    if not isinstance(items, list):
        raise InputError(f'{path}: expected an object with an "observations" list')
    if len(items) > MAX_OBSERVATIONS:
        raise InputError(
            f"{path} has {len(items):,} observations; at most {MAX_OBSERVATIONS} (a sweep meets "
            "tens of landmarks)"
        )
    column = {lm: k for k, lm in enumerate(landmark_ids)}
    rows, etas = [], []
    for n, item in enumerate(items):
        where = f"{path}: observations[{n}]"
        if not isinstance(item, dict):
            raise InputError(f"{where} is not an object")
        bearing = _number(item.get("bearing_deg"), f"{where}.bearing_deg")
        t_s = _number(item.get("t_s", float(n)), f"{where}.t_s")
        etas.append(_eta(item.get("landmark"), column, where))
        rows.append(
            {
                "sequence": n,
                "key_frame": n,
                "t_s": t_s,
                "heading_deg": bearing % 360,
                "offset_deg": 0.0,
                "bearing_deg": bearing % 360,
            }
        )
    order = np.argsort([r["t_s"] for r in rows], kind="stable")
    data = {"landmarks": list(landmark_ids), "observations": [rows[i] for i in order]}
    if raw.get("direction") is not None:
        if raw["direction"] not in ("cw", "ccw"):
            raise InputError(f'{path}: direction must be "cw" or "ccw"')
        data["direction"] = raw["direction"]
    eta = np.array([etas[i] for i in order], float).reshape(-1, len(landmark_ids))
    return Artifact(data, {"eta": eta})


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InputError(f"{where} must be a finite number, not {value!r}")
    return float(value)


def _eta(landmark, column: dict[str, int], where: str) -> np.ndarray:
    k = len(column)
    if isinstance(landmark, str):
        if landmark not in column:
            raise InputError(f"{where}.landmark: the site has no landmark {landmark!r}")
        eta = np.full(k, (1 - HARD_ID_PROBABILITY) / max(1, k - 1))
        eta[column[landmark]] = HARD_ID_PROBABILITY if k > 1 else 1.0
        return eta
    if isinstance(landmark, dict) and isinstance(landmark.get("probs"), dict):
        eta = np.zeros(k)
        for lm, p in landmark["probs"].items():
            if lm not in column:
                raise InputError(f"{where}.landmark.probs: the site has no landmark {lm!r}")
            eta[column[lm]] = _number(p, f"{where}.landmark.probs.{lm}")
        if (eta < 0).any() or eta.max() <= 0:
            raise InputError(f"{where}.landmark.probs must be non-negative and not all zero")
        eta = eta / eta.max()  # first by the largest, so huge values cannot overflow the sum
        return eta / eta.sum()
    raise InputError(f'{where}.landmark must be a landmark id or {{"probs": {{ID: p, ...}}}}')
