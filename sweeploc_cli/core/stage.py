"""What a stage is: the base class every stage implementation subclasses, and its artifact.

Stages compute, the pipeline persists: a stage gets a `StageContext` (site, site build, query
inputs, frame access) and the artifacts of the stages before it, and returns an `Artifact`.
It never names a file; `core/workspace.py` does. Everything the pipeline asks of a stage is
declared here, typed, with a default.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from sweeploc_cli.core.settings import Setting, settings_from_conf

if TYPE_CHECKING:
    from sweeploc_cli.core.context import StageContext

KINDS = ("detect", "track", "identify", "filter", "locate")
# What a stage may declare in `uses`: the query inputs whose digests enter its cache key.
INPUTS = ("video", "compass", "site", "prior", "camera")
# A stage with a negative preference is never picked by default (e.g. the oracle).
NEVER_DEFAULT = -1


@dataclass
class Artifact:
    """A stage's output: JSON-ready `data` plus optional numeric `arrays` (saved as NPZ)."""

    data: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(default_factory=dict)


class Stage:
    """Base class of a stage implementation.

    Subclasses set `kind` (one of KINDS), `name` (what `--stage KIND=NAME` selects), `version`
    (bump it when the output changes for the same input), a one-line `description`, `uses`
    (the query inputs it reads, from INPUTS) and `settings` (one `Setting` per key: default,
    help and allowed range; `default_conf` and `conf_ranges` are derived from it). `run`
    returns the artifact; heavy imports belong inside it so listing stages stays instant.

    `preference` decides the default: of the installed stages of a kind, the one with the
    highest preference runs unless the user chooses (ties go to the first name; a negative
    preference is never a default). `family` names the site-build product a stage needs
    (a detector family such as "cnn"): a detect stage whose family the site has built is
    preferred over one whose family it has not.
    """

    kind: ClassVar[str] = ""
    name: ClassVar[str] = ""
    version: ClassVar[int] = 1
    description: ClassVar[str] = ""
    uses: ClassVar[tuple[str, ...]] = ()
    settings: ClassVar[tuple[Setting, ...]] = ()
    preference: ClassVar[int] = 0
    family: ClassVar[str | None] = None
    # Derived from `settings` for every subclass; read them, do not declare them.
    default_conf: ClassVar[dict[str, Any]] = {}
    conf_ranges: ClassVar[dict[str, str]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "settings" not in cls.__dict__ and "default_conf" in cls.__dict__:
            # A plugin written against the older contract: plain default_conf/conf_ranges.
            cls.settings = settings_from_conf(cls.default_conf, cls.conf_ranges)
        names = [s.name for s in cls.settings]
        if len(set(names)) != len(names):
            raise TypeError(f"{cls.__qualname__} declares a setting twice: {names}")
        cls.default_conf = {s.name: s.default for s in cls.settings}
        cls.conf_ranges = {s.name: s.range for s in cls.settings if s.range is not None}

    def __init__(self, conf: dict[str, Any] | None = None):
        self.conf: dict[str, Any] = {**self.default_conf, **(conf or {})}

    def input_digests(self, ctx: StageContext) -> dict[str, str]:
        """Digests of inputs beyond `uses` (a detector build, a weights file) for the cache key.

        Also where a stage refuses a missing extra input, with an InputError, before anything
        is written: the pipeline calls it for every stage first.
        """
        return {}

    def reads_clip_truth(self) -> bool:
        """True when `run` reads the simulator's truth.json beside the video (detect=oracle, a
        baseline's stand-in for a user): `eval` skips such a variant once, with the reason,
        on a data set whose truths hold positions only."""
        return False

    def prepare(self, ctx: StageContext) -> None:
        """Build what the stage shares across queries (e.g. an image database) once, before a
        batch such as `eval` starts its workers. `ctx` has the site and its build only."""

    def load(self, ctx: StageContext) -> None:
        """Load what `run` reads from the site's build (a detector) into `ctx.resources`
        ahead of the first query, so that a server's first answer is already warm. `ctx` has
        the site, its build and the site's resources only."""

    def run(self, ctx: StageContext, upstream: dict[str, Artifact]) -> Artifact:
        raise NotImplementedError

    def fuses_with(self, before: Stage) -> bool:
        """True when `run_fused` can make `before`'s artifact and this stage's in one pass
        over the frames (track=kcf with a detector's detect: the clip is decoded once)."""
        return False

    def run_fused(
        self, before: Stage, ctx: StageContext, upstream: dict[str, Artifact]
    ) -> tuple[Artifact, Artifact, float]:
        """(before's artifact, this stage's, the seconds of the pass that were before's work).

        Both artifacts must equal what `before.run` then `run` would make: the pipeline fuses
        only when neither is cached, and caches each under its own key."""
        raise NotImplementedError
