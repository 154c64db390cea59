"""Every path of a run folder, and reading/writing the artifacts in it.

RUN/run.json                          what the run is about (inputs, stage choice)
RUN/<kind>/<impl>-<key8>/<kind>.json  a stage's artifact (schema sweeploc.<kind>)
RUN/<kind>/<impl>-<key8>/<kind>.npz   its arrays, when it has any
RUN/<kind>/<impl>-<key8>/manifest.json  written last: the artifact is complete
RUN/location.json                     the latest locate result, for people and scripts
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from sweeploc_cli.core.files import write_json_atomic
from sweeploc_cli.core.stage import Artifact
from sweeploc_cli.errors import InputError

RUN_SCHEMA = "sweeploc.run"
RUN_SCHEMA_VERSION = 1
MANIFEST_SCHEMA = "sweeploc.manifest"
MANIFEST_SCHEMA_VERSION = 1
ARTIFACT_SCHEMA_VERSION = 1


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
        run = _read_json(self.run_json)
        _check_schema(run, RUN_SCHEMA, RUN_SCHEMA_VERSION, self.run_json)
        return run

    # -- artifacts ---------------------------------------------------------------------

    def read_manifest(self, kind: str, impl: str, key: str) -> dict | None:
        """The manifest of a complete artifact with this key, or None."""
        path = self.stage_dir(kind, impl, key) / "manifest.json"
        if not path.is_file():
            return None
        manifest = _read_json(path)
        _check_schema(manifest, MANIFEST_SCHEMA, MANIFEST_SCHEMA_VERSION, path)
        return manifest if manifest.get("key") == key else None

    def load_artifact(self, kind: str, impl: str, key: str) -> Artifact:
        folder = self.stage_dir(kind, impl, key)
        data = _read_json(folder / f"{kind}.json")
        _check_schema(data, f"sweeploc.{kind}", ARTIFACT_SCHEMA_VERSION, folder / f"{kind}.json")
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
        self, kind: str, impl: str, key: str, artifact: Artifact, manifest: dict, replace=False
    ):
        """Write into a staging folder, manifest last, then rename into place.

        An artifact with this key that appeared meanwhile (another run on the same folder) is
        kept, unless `replace` (a forced rerun) asks for the new one.
        """
        final = self.stage_dir(kind, impl, key)
        final.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".partial-{final.name}-", dir=final.parent))
        os.chmod(staging, 0o755)  # mkdtemp makes it private; results are meant to be shared
        try:
            header = {
                "schema": f"sweeploc.{kind}",
                "schema_version": ARTIFACT_SCHEMA_VERSION,
                "stage": {k: manifest[k] for k in ("kind", "impl", "version", "conf", "key")},
            }
            write_json_atomic(staging / f"{kind}.json", {**header, **artifact.data})
            files = [f"{kind}.json"]
            if artifact.arrays:
                _save_npz(staging / f"{kind}.npz", artifact.arrays)
                files.append(f"{kind}.npz")
            write_json_atomic(
                staging / "manifest.json",
                {
                    "schema": MANIFEST_SCHEMA,
                    "schema_version": MANIFEST_SCHEMA_VERSION,
                    **manifest,
                    "files": files,
                },
            )
            if not replace and self.read_manifest(kind, impl, key) is not None:
                return  # another run on this folder just wrote the same artifact
            shutil.rmtree(final, ignore_errors=True)  # an incomplete or replaced one
            try:
                os.replace(staging, final)
            except OSError:
                # Another process renamed its identical artifact into place first.
                if self.read_manifest(kind, impl, key) is None:
                    raise
        finally:
            shutil.rmtree(staging, ignore_errors=True)


def _save_npz(path: Path, arrays: dict) -> None:
    for name, value in arrays.items():
        if np.asarray(value).dtype == object:
            raise TypeError(f"array {name!r} has dtype object; artifacts hold numbers only")
    with path.open("wb") as fh:
        np.savez_compressed(fh, **{k: np.asarray(v) for k, v in arrays.items()})
    os.chmod(path, 0o644)


def _read_json(path: Path) -> dict:
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read {path}: {exc}") from None
    if not isinstance(obj, dict):
        raise InputError(f"{path} is damaged (not a JSON object); delete it")
    return obj


def _check_schema(obj: dict, schema: str, version: int, path: Path) -> None:
    if obj.get("schema") != schema:
        raise InputError(f"{path} is not a {schema} file")
    found = obj.get("schema_version")
    if found != version:
        age = "an older" if isinstance(found, int) and found < version else "another"
        raise InputError(
            f"{path} was written by {age} sweeploc ({schema} v{found}, this one reads "
            f"v{version}); delete the run folder or choose another with --work"
        )
