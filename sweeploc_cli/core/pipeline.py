"""Chain detect -> track -> identify -> filter -> locate, caching each stage by content.

A stage is skipped only when its key matches: a hash of (kind, impl, version, conf, the keys
of the stages before it, and the digests of the query inputs it declares in `uses`). Every
artifact a stage returns is checked against its kind's contract (core/contract.py).
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from sweeploc_cli.core.context import StageContext
from sweeploc_cli.core.contract import check_artifact
from sweeploc_cli.core.registry import StageRegistry, stage_registry
from sweeploc_cli.core.selection import Selection
from sweeploc_cli.core.stage import KINDS, Artifact, Stage
from sweeploc_cli.core.workspace import Workspace
from sweeploc_cli.errors import InputError

log = logging.getLogger(__name__)
Progress = Callable[[str, str], None]


def input_digests(ctx: StageContext, stage: Stage) -> dict[str, str | None]:
    """The digests of the query inputs the stage `uses`, plus its own `input_digests`."""
    digests: dict[str, str | None] = {}
    for name in stage.uses:
        if name == "video":
            digests[name] = ctx.video.digest() if ctx.video else None
        elif name == "compass":
            digests[name] = ctx.compass.digest() if ctx.compass else None
        elif name == "site":
            digests[name] = ctx.build.digest() if ctx.build else None
        elif name == "prior":
            digests[name] = None if ctx.prior is None else json.dumps(vars(ctx.prior))
        elif name == "camera":
            digests[name] = None if ctx.camera is None else json.dumps(ctx.camera.as_dict())
    digests.update(stage.input_digests(ctx))
    return digests


def check_stage_inputs(
    ctx: StageContext, selection: Selection, registry: StageRegistry, kinds: Iterable[str] = KINDS
) -> None:
    """Let each stage refuse its extra inputs (a missing detector, weights file, truth.json)
    before anything is written."""
    for kind in kinds:
        selection.stage(registry, kind).input_digests(ctx)


def content_key(stage: Stage, upstream_keys: dict[str, str], digests: dict[str, str | None]) -> str:
    blob = json.dumps(
        {
            "kind": stage.kind,
            "impl": stage.name,
            "version": stage.version,
            "conf": stage.conf,
            "upstream": upstream_keys,
            "inputs": digests,
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()


# -- running ---------------------------------------------------------------------------------


@dataclass
class StageRecord:
    kind: str
    impl: str
    key: str
    elapsed_s: float
    cached: bool


@dataclass
class RunResult:
    artifacts: dict[str, Artifact]
    records: dict[str, StageRecord]

    def timings(self) -> dict[str, float]:
        t = {kind: round(r.elapsed_s, 4) for kind, r in self.records.items()}
        t["total"] = round(sum(t.values()), 4)
        return t


def run_pipeline(
    ctx: StageContext,
    selection: Selection,
    workspace: Workspace | None = None,
    registry: StageRegistry | None = None,
    kinds: Iterable[str] = KINDS,
    force: Iterable[str] = (),
    require_cached: Iterable[str] = (),
    upstream: dict[str, Artifact] | None = None,
    progress: Progress | None = None,
) -> RunResult:
    """Run `kinds` in order; reuse an artifact when its key matches (unless forced).

    require_cached: kinds that must already be in the workspace (run-stage's upstream).
    upstream: artifacts given directly (e.g. `triangulate`), keyed by kind.
    progress(kind, status) is told when each stage starts and how it ended.
    """
    registry = registry or stage_registry()
    force, require_cached = set(force), set(require_cached)
    artifacts = dict(upstream or {})
    keys = {kind: _given_key(a) for kind, a in artifacts.items()}
    records: dict[str, StageRecord] = {}
    for kind in kinds:
        stage = selection.stage(registry, kind)
        digests = input_digests(ctx, stage)  # hashes files: once per stage
        key = content_key(stage, dict(keys), digests)
        manifest = None
        if workspace is not None and kind not in force:
            manifest = workspace.read_manifest(kind, stage.name, key)
        if manifest is not None and workspace is not None:
            artifacts[kind] = workspace.load_artifact(kind, stage.name, key)
            records[kind] = StageRecord(kind, stage.name, key, manifest["elapsed_s"], True)
            _tell(progress, kind, "cached")
        elif kind in require_cached:
            where = workspace.root if workspace is not None else "the run"
            raise InputError(
                f"{where} has no {kind}={stage.name} artifact for these settings; "
                f"run `sweeploc locate` with them first"
            )
        else:
            _tell(progress, kind, "running")
            artifact, elapsed = _run_stage(stage, ctx, artifacts)
            if workspace is not None:
                manifest = _manifest(stage, key, keys, digests, elapsed)
                workspace.save_artifact(
                    kind, stage.name, key, artifact, manifest, replace=kind in force
                )
            artifacts[kind] = artifact
            records[kind] = StageRecord(kind, stage.name, key, elapsed, False)
            _tell(progress, kind, f"{elapsed:.2f} s")
        keys[kind] = key
    return RunResult(artifacts, records)


def _run_stage(
    stage: Stage, ctx: StageContext, artifacts: dict[str, Artifact]
) -> tuple[Artifact, float]:
    """The stage's checked artifact and how long it took."""
    started = time.perf_counter()
    artifact = check_artifact(stage, stage.run(ctx, dict(artifacts)))
    return artifact, time.perf_counter() - started


def _manifest(
    stage: Stage,
    key: str,
    upstream_keys: dict[str, str],
    digests: dict[str, str | None],
    elapsed_s: float,
) -> dict:
    """What the store writes last beside an artifact: how it was made."""
    return {
        "kind": stage.kind,
        "impl": stage.name,
        "version": stage.version,
        "conf": stage.conf,
        "key": key,
        "upstream": dict(upstream_keys),
        "inputs": digests,
        "elapsed_s": round(elapsed_s, 4),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def _given_key(artifact: Artifact) -> str:
    blob = json.dumps(artifact.data, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def _tell(progress: Progress | None, kind: str, status: str) -> None:
    if progress is not None:
        progress(kind, status)
