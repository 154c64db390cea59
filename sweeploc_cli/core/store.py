"""The one product store: content-keyed folders that are complete or absent.

A product (a stage artifact in a run folder, a site build, a detector build) is written into
a hidden staging folder beside its final place, its manifest last, and renamed into place, so
an interrupted write never looks complete. The manifest starts with the product's schema and
version, and `read_manifest` is the one place that checks them.
"""

from __future__ import annotations

import glob
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sweeploc_cli.core.files import write_json_atomic
from sweeploc_cli.errors import InputError
from sweeploc_cli.json_reader import read_json_file

# fill(staging folder) writes the product's files and returns its manifest fields.
Fill = Callable[[Path], dict[str, Any]]
# carry(old final folder, staging folder) moves what a rebuild keeps (e.g. detectors).
Carry = Callable[[Path, Path], None]


@dataclass(frozen=True)
class ProductKind:
    """A kind of product: its manifest's file name and schema, and what to do when stale."""

    schema: str
    version: int
    manifest: str = "manifest.json"
    stale_hint: str = "delete it and rebuild"


class ProductStore:
    """Writes and reads products of one kind."""

    def __init__(self, kind: ProductKind):
        self.kind = kind

    def read_manifest(self, folder: Path, strict: bool = False) -> dict[str, Any] | None:
        """The manifest of the complete product in `folder`, or None when there is none.

        strict: a damaged manifest or one of another schema version is an InputError (a run
        folder the user pointed at) instead of "absent" (a build that is simply remade).
        """
        path = Path(folder) / self.kind.manifest
        if not path.is_file():
            return None
        try:
            manifest = read_json_object(path)
            check_schema(manifest, self.kind.schema, self.kind.version, path, self.kind.stale_hint)
        except InputError:
            if strict:
                raise
            return None
        return manifest

    def write(
        self, folder: Path, fill: Fill, *, replace: bool = True, carry: Carry | None = None
    ) -> dict[str, Any]:
        """Write the product into `folder` through a staging folder; returns its manifest.

        replace=False keeps a complete product that appeared meanwhile (another process
        writing the same content key) instead of replacing it.
        """
        folder = Path(folder)
        with staging_folder(folder) as staging:
            fields = fill(staging)
            files = sorted(p.name for p in staging.iterdir())
            manifest = {
                "schema": self.kind.schema,
                "schema_version": self.kind.version,
                **fields,
                "files": files,
            }
            write_json_atomic(staging / self.kind.manifest, manifest)
            if not replace:
                current = self.read_manifest(folder)
                if current is not None:
                    return current
            if carry is not None and folder.is_dir():
                carry(folder, staging)
            publish(staging, folder, lambda: self.read_manifest(folder) is not None)
        return manifest


@contextmanager
def staging_folder(final: Path) -> Iterator[Path]:
    """A hidden folder beside `final`, removed afterwards unless it was published."""
    final.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".partial-{final.name}-", dir=final.parent))
    os.chmod(staging, 0o755)  # mkdtemp makes it private; products are meant to be shared
    try:
        yield staging
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def publish(staging: Path, final: Path, complete: Callable[[], bool] | None = None) -> None:
    """Rename `staging` to `final`, replacing what is there.

    The old product is first renamed away whole (into a hidden `.partial-NAME-old-*` folder,
    removed afterwards), never deleted in place: a process killed mid-way leaves the old
    product or the new one, never half of one under its final name with its manifest intact.
    When another process renames its identical product into place between our move and our
    rename, ours is dropped if `complete()` says theirs is whole.
    """
    old = None
    if final.exists():
        old = Path(tempfile.mkdtemp(prefix=f".partial-{final.name}-old-", dir=final.parent))
        try:
            os.replace(final, old / final.name)
        except FileNotFoundError:  # another writer moved it away meanwhile
            pass
    try:
        os.replace(staging, final)
    except OSError:
        if complete is None or not complete():
            if old is not None and not final.exists():  # put the old product back
                with suppress(OSError):
                    os.replace(old / final.name, final)
            raise
    finally:
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


def remove_staging_leftovers(folder: Path, name: str | None = None) -> list[Path]:
    """Remove the staging folders that killed writers left in `folder`; returns them.

    name: only those of the product `name` (`.partial-NAME-*`), else every `.partial-*`.
    Only for a caller that holds the lock of every writer there (sitebuild's build lock):
    without it, a running writer's staging folder could be removed under it. Readers never
    look at these folders either way.
    """
    folder = Path(folder)
    pattern = f".partial-{glob.escape(name)}-*" if name else ".partial-*"
    found = sorted(folder.glob(pattern)) if folder.is_dir() else []
    for leftover in found:
        shutil.rmtree(leftover, ignore_errors=True)
    return found


def read_json_object(path: Path) -> dict[str, Any]:
    try:
        obj = read_json_file(path)
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read {path}: {exc}") from None
    if not isinstance(obj, dict):
        raise InputError(f"{path} is damaged (not a JSON object); delete it")
    return obj


def check_schema(obj: dict[str, Any], schema: str, version: int, path: Path, hint: str) -> None:
    """The one schema check of every product file: name and version must match."""
    if obj.get("schema") != schema:
        raise InputError(f"{path} is not a {schema} file")
    found = obj.get("schema_version")
    if found != version:
        age = "an older" if isinstance(found, int) and found < version else "another"
        raise InputError(
            f"{path} was written by {age} sweeploc ({schema} v{found}, this one reads "
            f"v{version}); {hint}"
        )
