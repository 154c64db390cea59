"""The artifact contract between stages: what each kind must return (docs/stages.md).

The pipeline checks every artifact right after `run`, so a stage that returns the wrong thing
fails with one line naming the stage and the key, instead of a KeyError three stages later.
Only what later stages rely on is required; a stage may add more.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sweeploc_cli.core.stage import Artifact, Stage
from sweeploc_cli.errors import StageContractError


@dataclass(frozen=True)
class ArraySpec:
    """An array's rank and named dimensions: "R" must agree across the artifact's arrays,
    a number is fixed, "K" is the number of landmarks and "K+1" that plus the background."""

    name: str
    dims: tuple[str, ...]


@dataclass(frozen=True)
class KindContract:
    data: dict[str, type | tuple[type, ...]]
    arrays: tuple[ArraySpec, ...] = ()
    # Keys of `data` whose list length fixes a dimension, e.g. one eta row per observation.
    lengths: dict[str, str] = field(default_factory=dict)


_BOX_ARRAYS = (
    ArraySpec("frame_index", ("R",)),
    ArraySpec("box_xywh", ("R", "4")),
    ArraySpec("score", ("R",)),
    ArraySpec("probs", ("R", "K+1")),
)

CONTRACTS: dict[str, KindContract] = {
    "detect": KindContract(data={"landmarks": list}, arrays=_BOX_ARRAYS),
    "track": KindContract(
        data={"landmarks": list}, arrays=(ArraySpec("sequence", ("R",)), *_BOX_ARRAYS)
    ),
    "identify": KindContract(
        data={"landmarks": list, "observations": list, "direction": str},
        arrays=(ArraySpec("eta", ("N", "K")),),
        lengths={"observations": "N"},
    ),
    "filter": KindContract(data={"observations": list, "direction": str, "method": str}),
    "locate": KindContract(
        data={"success": bool, "xy_m": (list, type(None)), "reason": (str, type(None))}
    ),
}


def check_artifact(stage: Stage, artifact: object) -> Artifact:
    """The artifact, or a StageContractError naming the stage and what is wrong."""
    who = f"{stage.kind}={stage.name} ({type(stage).__module__})"
    if not isinstance(artifact, Artifact):
        raise StageContractError(f"{who} returned {type(artifact).__name__}, not an Artifact")
    if not isinstance(artifact.data, dict) or not isinstance(artifact.arrays, dict):
        raise StageContractError(f"{who}: Artifact.data and .arrays must be dicts")
    contract = CONTRACTS.get(stage.kind)
    if contract is None:
        return artifact
    for key, expected in contract.data.items():
        if key not in artifact.data:
            raise StageContractError(f"{who}: the artifact has no {key!r} in its data")
        if not isinstance(artifact.data[key], expected):
            names = expected if isinstance(expected, tuple) else (expected,)
            raise StageContractError(
                f"{who}: data {key!r} must be {' or '.join(t.__name__ for t in names)}, "
                f"got {type(artifact.data[key]).__name__}"
            )
    sizes: dict[str, int] = {}
    if "landmarks" in artifact.data:
        sizes["K"] = len(artifact.data["landmarks"])
        sizes["K+1"] = sizes["K"] + 1
    for key, dim in contract.lengths.items():
        sizes[dim] = len(artifact.data[key])
    for spec in contract.arrays:
        _check_array(who, artifact.arrays, spec, sizes)
    return artifact


def _check_array(who: str, arrays: dict, spec: ArraySpec, sizes: dict[str, int]) -> None:
    if spec.name not in arrays:
        raise StageContractError(f"{who}: the artifact has no array {spec.name!r}")
    value = np.asarray(arrays[spec.name])
    if value.dtype == object:
        raise StageContractError(f"{who}: array {spec.name!r} holds objects, not numbers")
    if value.ndim != len(spec.dims):
        raise StageContractError(
            f"{who}: array {spec.name!r} has {value.ndim} dimension(s), expected "
            f"{len(spec.dims)} ({', '.join(spec.dims)})"
        )
    for axis, (dim, found) in enumerate(zip(spec.dims, value.shape, strict=True)):
        expected = int(dim) if dim.isdigit() else sizes.setdefault(dim, found)
        if found != expected:
            raise StageContractError(
                f"{who}: array {spec.name!r} has {found} along axis {axis} ({dim}), "
                f"expected {expected}"
            )
