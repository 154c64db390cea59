"""Every path of a run folder, and reading/writing the artifacts in it.

RUN/run.json                          what the run is about (inputs, stage choice)
RUN/<kind>/<impl>-<key8>/<kind>.json  a stage's artifact (schema sweeploc.<kind>)
RUN/<kind>/<impl>-<key8>/<kind>.npz   its arrays, when it has any
RUN/<kind>/<impl>-<key8>/manifest.json  written last: the artifact is complete
RUN/location.json                     the latest locate result, for people and scripts
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from sweeploc_cli.core.files import write_json_atomic, write_npz_atomic
from sweeploc_cli.core.stage import Artifact
from sweeploc_cli.core.store import ProductKind, ProductStore, check_schema, read_json_object
from sweeploc_cli.errors import InputError

RUN_SCHEMA = "sweeploc.run"
RUN_SCHEMA_VERSION = 1
MANIFEST_SCHEMA = "sweeploc.manifest"
MANIFEST_SCHEMA_VERSION = 1
ARTIFACT_SCHEMA_VERSION = 1
STALE_HINT = "delete the run folder or choose another with --work"
ARTIFACTS = ProductStore(
    ProductKind(MANIFEST_SCHEMA, MANIFEST_SCHEMA_VERSION, "manifest.json", STALE_HINT)
)


class Workspace:
    def __init__(self, root: str | Path):
        self.root = Path(root)

    @property
    def run_json(self) -> Path:
        return self.root / "run.json"

    @property
    def location_json(self) -> Path:
        return self.root / "location.json"

    def stage_dir(self, kind: str, impl: str, key: str) -> Path:
        return self.root / kind / f"{impl}-{key[:8]}"

    # -- run description ---------------------------------------------------------------

    def write_run(self, run: dict) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        write_json_atomic(
            self.run_json, {"schema": RUN_SCHEMA, "schema_version": RUN_SCHEMA_VERSION, **run}
        )

    def read_run(self) -> dict:
        if not self.run_json.is_file():
            raise InputError(f"{self.root} is not a run folder (no run.json)")
        run = read_json_object(self.run_json)
        check_schema(run, RUN_SCHEMA, RUN_SCHEMA_VERSION, self.run_json, STALE_HINT)
        return run

    # -- artifacts ---------------------------------------------------------------------

    def read_manifest(self, kind: str, impl: str, key: str) -> dict | None:
        """The manifest of a complete artifact with this key, or None."""
        manifest = ARTIFACTS.read_manifest(self.stage_dir(kind, impl, key), strict=True)
        return manifest if manifest is not None and manifest.get("key") == key else None

    def load_artifact(self, kind: str, impl: str, key: str) -> Artifact:
        folder = self.stage_dir(kind, impl, key)
        path = folder / f"{kind}.json"
        data = read_json_object(path)
        check_schema(data, f"sweeploc.{kind}", ARTIFACT_SCHEMA_VERSION, path, STALE_HINT)
        arrays = {}
        npz = folder / f"{kind}.npz"
        if npz.is_file():
            try:
                with np.load(npz, allow_pickle=False) as loaded:
                    arrays = {name: loaded[name] for name in loaded.files}
            except (OSError, ValueError, zipfile.BadZipFile) as exc:
                raise InputError(
                    f"{npz} is damaged ({exc}); rerun with --force {kind} or delete {folder}"
                ) from None
        payload = {k: v for k, v in data.items() if k not in ("schema", "schema_version", "stage")}
        return Artifact(payload, arrays)

    def save_artifact(
        self,
        kind: str,
        impl: str,
        key: str,
        artifact: Artifact,
        manifest: dict,
        replace: bool = False,
    ) -> None:
        """Store the artifact under its key (core/store.py: staged, manifest last, renamed).

        An artifact with this key that appeared meanwhile (another run on the same folder) is
        kept, unless `replace` (a forced rerun) asks for the new one.
        """

        def fill(staging: Path) -> dict:
            header = {
                "schema": f"sweeploc.{kind}",
                "schema_version": ARTIFACT_SCHEMA_VERSION,
                "stage": {k: manifest[k] for k in ("kind", "impl", "version", "conf", "key")},
            }
            write_json_atomic(staging / f"{kind}.json", {**header, **artifact.data})
            if artifact.arrays:
                write_npz_atomic(staging / f"{kind}.npz", artifact.arrays)
            return manifest

        ARTIFACTS.write(self.stage_dir(kind, impl, key), fill, replace=replace)
