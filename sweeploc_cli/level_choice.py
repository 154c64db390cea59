"""A site with several levels, opened for queries: every level is a `Site` of its own, and a
query that does not say its level runs on each and keeps the level whose answer fits best
(docs/site-pack.md#several-levels, docs/commands.md#the-level-of-a-site-with-several).

Why per level, not one model over all floors: every stage already works on one floor plan, so
a level needs nothing new; the price is that the stages run once per level (measured in
docs/results.md).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sweeploc_cli.core.context import StageContext
from sweeploc_cli.core.files import write_json_atomic
from sweeploc_cli.core.registry import StageRegistry
from sweeploc_cli.core.selection import Selection
from sweeploc_cli.core.stage import KINDS
from sweeploc_cli.core.workspace import Workspace
from sweeploc_cli.errors import InputError, SweepLocError
from sweeploc_cli.models.levels import Level, Levels, read_levels
from sweeploc_cli.site_runtime import Location, PathLike, Settings, Site, Stages, open_site

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LevelChoice:
    """Which level a query was answered on, and how sure the choice is."""

    level: Level
    confidence: float  # 1.0 when the level was given
    chosen_by: str  # "given" or "score"
    scores: dict[str, float | None]  # per level id; None for a level that found nothing
    refused: str | None = None  # why the best level is not believed (chance fits as well)

    def as_dict(self) -> dict[str, Any]:
        return {
            "id": self.level.id,
            "name": self.level.name,
            "ordinal": self.level.ordinal,
            "confidence": round(self.confidence, 4),
            "chosen_by": self.chosen_by,
            "scores": {k: None if v is None else round(v, 3) for k, v in self.scores.items()},
            "chance_score": CHANCE_SCORE,
        }


def level_score(location: Location) -> float | None:
    """How well one level explains a sweep: a log-likelihood ratio against bearings that
    fall anywhere, or None when the level explains nothing (no fix).

    Each landmark the locate stage was given is right with the filter's confidence p, and
    then its bearing residual r (bias removed) is normal with SIGMA_DEG; if wrong, its
    bearing is uniform over 360 degrees. So it adds log(p * 360 * N(r; SIGMA_DEG) + 1 - p):
    up to log(360 / (SIGMA_DEG * sqrt(2 pi))) = 3.9 for a sure landmark on its line, about 0
    for an unsure one, and log(1 - p), below 0, for a sure one the fix leaves off its line.
    That last term is what tells the floors apart: a wrong floor's fix rests on a few
    landmarks and leaves confident ones unexplained (measured on a tuning set: every level
    choice right, the smallest margin 4, where counting the inliers alone left 0.01).
    """
    if not location.success:
        return None
    score = 0.0
    for lm in location.landmarks:
        p = lm.get("confidence")
        p = MAX_LABEL_CONFIDENCE if p is None else min(float(p), MAX_LABEL_CONFIDENCE)
        residual = lm.get("residual_deg")
        on_line = 0.0
        if residual is not None:
            z = float(residual) / SIGMA_DEG
            on_line = math.exp(-0.5 * z * z) / (SIGMA_DEG * math.sqrt(2 * math.pi))
        score += math.log(p * 360.0 * on_line + 1.0 - p)
    return score


SIGMA_DEG = 3.0  # a bearing's typical error: the simulated compass noise, the ROI's centre
# No label is certain: a landmark the filter is sure of may still be a look-alike, so a sure
# landmark off the fix's line costs log(0.01), not minus infinity.
MAX_LABEL_CONFIDENCE = 0.99


# What a fix on the wrong floor scores: the locator picks the position and bias that fit a
# few of its bearings best, so chance alone reaches a few units. On the tuning sets (40 + 20
# mall sweeps, seeds 161 and 163) 39 of 42 fixes on the wrong floor scored below 8, and 46 of
# 54 on the right floor above it (most of the 8 below were off by 2-30 m). "Chance" is one more
# hypothesis in the choice, scoring this: a level must beat it to be believed.
CHANCE_SCORE = 8.0


def choose_level(levels: Levels, locations: Mapping[str, Location | None]) -> LevelChoice:
    """The level with the best `level_score`; its confidence is its share of the posterior
    over the levels and chance (equal priors; the scores are log-likelihood ratios). A level
    given None (its stages refused the query) scores nothing. `refused` is set when no level
    beats chance."""
    scores = {
        lv.id: None if (location := locations[lv.id]) is None else level_score(location)
        for lv in levels.levels
        if lv.id in locations
    }
    scored = {k: v for k, v in scores.items() if v is not None}
    if not scored:  # no level localized: report the failure of the first that ran
        first = next(lv for lv in levels.levels if locations.get(lv.id) is not None)
        return LevelChoice(first, 0.0, "score", scores)
    best = max(scored, key=lambda k: scored[k])
    top = max(scored[best], CHANCE_SCORE)
    weights = [math.exp(v - top) for v in (*scored.values(), CHANCE_SCORE)]
    confidence = math.exp(scored[best] - top) / sum(weights)
    refused = None
    if scored[best] < CHANCE_SCORE:
        refused = (
            f"no level's landmarks explain the sweep: the best fix, on level {best}, scores "
            f"{scored[best]:.1f}, below the {CHANCE_SCORE:g} a fix on the wrong floor reaches"
        )
    return LevelChoice(levels.level(best), confidence, "score", scores, refused)


def with_level(locations: Mapping[str, Location | None], choice: LevelChoice) -> Location:
    """The chosen level's Location, saying which level it is and how sure the choice is; not
    localized when the choice was refused (chance explains the fix as well)."""
    location = locations[choice.level.id]
    assert location is not None  # choose_level picks a level that ran
    if choice.refused is not None and location.success:
        location = dataclasses.replace(
            location, success=False, reason=choice.refused, xy_m=None, uncertainty_m=None,
            covariance_m2=None, regions=None, crb_m=None, intersections=[],
            low_confidence=None, low_confidence_reason=None,
        )  # fmt: skip
    return dataclasses.replace(location, level=choice.as_dict())


class MultiLevelSite:
    """A site with several levels, each a `Site` opened (build loaded) the first time a query
    needs it and kept; `locate` answers a query on the level it names, or on the level that
    fits best."""

    def __init__(self, levels: Levels, opener: Callable[[Path], Site] = open_site):
        self.levels = levels
        self._opener = opener
        self._sites: dict[str, Site] = {}

    @property
    def name(self) -> str:
        return self.levels.name

    @property
    def folder(self) -> Path:
        return self.levels.folder

    @property
    def level_ids(self) -> list[str]:
        return self.levels.ids

    def __repr__(self) -> str:
        return f"<MultiLevelSite {self.name}: levels {', '.join(self.level_ids)}, {self.folder}>"

    def level(self, level_id: str) -> Site:
        """The open Site of one level (an InputError for an unknown id or an unbuilt level)."""
        lv = self.levels.level(level_id)
        if lv.id not in self._sites:
            self._sites[lv.id] = self._opener(lv.folder)
        return self._sites[lv.id]

    def load_stages(self, stages: Stages | None = None, settings: Settings | None = None) -> None:
        for level_id in self.level_ids:
            self.level(level_id).load_stages(stages, settings)

    def locate(
        self,
        video: PathLike,
        compass: PathLike | None = None,
        *,
        level: str | None = None,
        work: PathLike | None = None,
        **options: Any,
    ) -> Location:
        """`Site.locate` on level `level`, or on every level, keeping the best (the answer's
        `level` says which and how sure). `work`: a run folder; each level gets WORK/levels/ID."""
        chosen = self.levels.levels if level is None else (self.levels.level(level),)
        sites = {lv.id: self.level(lv.id) for lv in chosen}  # an unbuilt level fails here
        locations = each_level(
            sites,
            lambda level_id, site: site.locate(
                video, compass, work=None if work is None else Path(work) / "levels" / level_id,
                **options,
            ),
        )  # fmt: skip
        if level is not None:
            lv = chosen[0]
            given = locations[lv.id]
            assert given is not None  # one level alone raises its own error
            choice = LevelChoice(lv, 1.0, "given", {lv.id: level_score(given)})
        else:
            choice = choose_level(self.levels, locations)
        location = with_level(locations, choice)
        if work is not None:
            write_json_atomic(Workspace(Path(work)).location_json, location.as_dict())
        return location

    def run_levels(
        self,
        contexts: Mapping[str, StageContext],
        selection: Selection,
        workspace_for: Callable[[str], Workspace | None],
        kinds: Iterable[str] = KINDS,
    ) -> dict[str, Location | None]:
        """Each level's Location for one query opened on every level (`contexts`, by level
        id), with the same stages; workspace_for(level id) is its run folder or None."""
        kinds = tuple(kinds)
        sites = {level_id: self.level(level_id) for level_id in contexts}

        def run(level_id: str, site: Site) -> Location:
            site.check_inputs(contexts[level_id], selection, kinds)
            return site.run(contexts[level_id], selection, workspace_for(level_id), kinds=kinds)

        return each_level(sites, run)

    def plot(self, location: Location, path: PathLike) -> None:
        level = (location.level or {}).get("id")
        if level is None:
            raise InputError("the location does not say its level")
        self.level(str(level)).plot(location, path)


def each_level(
    sites: Mapping[str, Site], run: Callable[[str, Site], Location]
) -> dict[str, Location | None]:
    """run(level id, site) on each level; None for a level whose stages refused the query
    (a wrong floor's stage may find nothing it can use), unless every level did: then the
    first level's error is raised, since it is the query's, not a floor's."""
    found: dict[str, Location | None] = {}
    first: SweepLocError | None = None
    for level_id, site in sites.items():
        try:
            found[level_id] = run(level_id, site)
        except SweepLocError as exc:
            log.info("level %s: %s", level_id, exc)
            found[level_id], first = None, first or exc
    if first is not None and all(v is None for v in found.values()):
        raise first
    return found


def open_any_site(path: PathLike, registry: StageRegistry | None = None) -> Site | MultiLevelSite:
    """The `Site` of a single-level pack, or the `MultiLevelSite` of a site with levels."""
    levels = read_levels(path)
    if levels is None:
        return open_site(path, registry)
    return MultiLevelSite(levels, opener=lambda folder: open_site(folder, registry))
