"""What a stage is: the base class every stage implementation subclasses, and its artifact.

Stages compute, the pipeline persists: a stage gets a `StageContext` (site, site build, query
inputs, frame access) and the artifacts of the stages before it, and returns an `Artifact`.
It never names a file; `workspace.py` does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

if TYPE_CHECKING:
    from sweeploc_cli.core.context import StageContext

KINDS = ("detect", "track", "identify", "filter", "locate")
# What a stage may declare in `uses`: the query inputs whose digests enter its cache key.
INPUTS = ("video", "compass", "site", "prior", "camera")


@dataclass
class Artifact:
    """A stage's output: JSON-ready `data` plus optional numeric `arrays` (saved as NPZ)."""

    data: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(default_factory=dict)


class Stage:
    """Base class of a stage implementation.

    Subclasses set `kind` (one of KINDS), `name` (what `--stage KIND=NAME` selects), `version`
    (bump it when the output changes for the same input), `default_conf`, a one-line
    `description`, `uses` (the query inputs it reads, from INPUTS) and optionally
    `conf_ranges` (the allowed values of numeric settings). `run` returns the
    artifact; heavy imports belong inside it so listing stages stays instant.
    """

    kind: ClassVar[str] = ""
    name: ClassVar[str] = ""
    version: ClassVar[int] = 1
    default_conf: ClassVar[dict[str, Any]] = {}
    # Allowed values of numeric settings, checked before the stage runs: ">0", ">=2", "0..1".
    conf_ranges: ClassVar[dict[str, str]] = {}
    description: ClassVar[str] = ""
    uses: ClassVar[tuple[str, ...]] = ()
    # Never picked by default (e.g. the oracle, which reads ground truth).
    default_allowed: ClassVar[bool] = True

    def __init__(self, conf: dict[str, Any] | None = None):
        self.conf = {**self.default_conf, **(conf or {})}

    def run(self, ctx: StageContext, upstream: dict[str, Artifact]) -> Artifact:
        raise NotImplementedError
