"""The base class of the locate stages: sightings in, location.json's dict out.

A locate stage reads the filter's observations, turns them into `Sightings`, solves for a
position, and returns `location_result(...)` or `failure(...)` (stagekit/location_record.py).
A failed localization is a normal result (success False with a reason).
"""

from __future__ import annotations

from typing import Any

from sweeploc_cli.core.context import Prior, StageContext
from sweeploc_cli.core.stage import Artifact, Stage
from sweeploc_cli.models.site import Site
from sweeploc_cli.models.site_build import SiteBuild
from sweeploc_cli.stagekit.location_record import too_few_landmarks, with_confidence
from sweeploc_cli.stagekit.sightings import Sightings, observations_of, usable_sightings


class Locator(Stage):
    """Base of the locate stages: reads the filter's observations, merges repeated sightings,
    fails cleanly with too few landmarks, and hands the rest to `solve`."""

    kind = "locate"
    uses = ("site",)

    def run(self, ctx: StageContext, upstream: dict[str, Artifact]) -> Artifact:
        # triangulate has observations but no video: say where nothing was found
        source = "the video" if ctx.video is not None else "the observations"
        observations = observations_of(upstream)
        return Artifact(data=self.locate(ctx.site, ctx.build, observations, ctx.prior, source))

    def locate(
        self,
        site: Site,
        build: SiteBuild | None,
        observations: list[dict[str, Any]],
        prior: Prior | None = None,
        source: str = "the video",
    ) -> dict[str, Any]:
        """location.json's dict; callable without a context (tests, notebooks)."""
        sightings = usable_sightings(observations, build)
        too_few = too_few_landmarks(self.name, sightings, self.landmarks_needed(), source)
        if too_few is not None:
            return with_confidence(too_few)
        return with_confidence(self.solve(site, build, sightings, prior))

    def landmarks_needed(self) -> int:
        return 2

    def solve(
        self, site: Site, build: SiteBuild, sightings: Sightings, prior: Prior | None
    ) -> dict[str, Any]:
        raise NotImplementedError
