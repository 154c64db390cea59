"""A locate request's multipart body, streamed into a private temporary folder.

The body is parsed as it arrives (python-multipart's streaming parser, which Starlette uses
too, but writing into a folder of our own instead of the system's temporary files), so a
60 MB video is never held in memory, the size cap holds for bodies without a
Content-Length, and the whole folder goes when the request ends, whatever happened.
"""

from __future__ import annotations

import asyncio
import json
import re
import shutil
import tempfile
import time
from collections.abc import AsyncIterator, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from python_multipart.exceptions import FormParserError
from python_multipart.multipart import Field, File, FormParser, create_form_parser

if TYPE_CHECKING:
    from sweeploc_cli.serve.workers import Reply

VIDEO_SUFFIXES = {".mp4", ".m4v", ".mov", ".webm", ".mkv", ".avi", ".3gp"}
COMPASS_SUFFIXES = {".csv", ".txt", ".json"}
FILE_FIELDS = {"video", "compass"}
TEXT_FIELDS = {"compass_offset_s", "prior", "hfov_deg", "level"}
MAX_TEXT_FIELD_BYTES = 1024
MAX_FIELD_BYTES = 4 * 2**20  # a compass log sent as a text field (curl -F compass=<log.csv)
MAX_FIELDS = 16


class UploadError(Exception):
    """An upload refused before it reaches a worker; `status` is the HTTP status."""

    def __init__(self, status: int, code: str, message: str):
        super().__init__(message)
        self.status, self.code = status, code


@dataclass
class Upload:
    """What a locate request brought: its files (as saved in `folder`), their names as the
    client gave them, and its text fields."""

    folder: Path
    files: dict[str, Path] = field(default_factory=dict)
    client_names: dict[str, str] = field(default_factory=dict)
    fields: dict[str, str] = field(default_factory=dict)


@contextmanager
def upload_folder(parent: Path | None = None) -> Iterator[Path]:
    """A folder only this process can read (mode 0700), removed at the end."""
    folder = Path(tempfile.mkdtemp(prefix="sweeploc-upload-", dir=parent))
    try:
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)


async def receive_upload(
    chunks: AsyncIterator[bytes],
    headers: dict[str, str],
    folder: Path,
    max_bytes: int,
    timeout_s: float,
) -> Upload:
    """Parse the body into `folder`: at most `max_bytes`, within `timeout_s` in all."""
    length = headers.get("content-length")
    if length is not None and length.isdigit() and int(length) > max_bytes:
        raise too_large(max_bytes)
    content_type = headers.get("content-type", "")
    if not content_type.lower().startswith("multipart/form-data"):
        raise UploadError(
            415, "not_multipart", "send the video and the compass log as multipart/form-data"
        )
    upload = Upload(folder)
    parser = _parser(content_type, upload)
    received = 0
    try:
        async with asyncio.timeout(timeout_s):
            async for chunk in chunks:
                received += len(chunk)
                if received > max_bytes:
                    raise too_large(max_bytes)
                parser.write(chunk)
        parser.finalize()
    except TimeoutError:
        raise UploadError(
            408, "upload_timeout", f"the upload took longer than {timeout_s:g} s"
        ) from None
    except (FormParserError, ValueError) as exc:
        raise UploadError(
            400, "bad_multipart", f"the multipart body is malformed ({exc})"
        ) from None
    return upload


def keep_upload(upload: Upload, reply: Reply, keep: Path) -> Path:
    """Copy a query's files, and the worker's answer, into a new folder under `keep`
    (`serve --keep-uploads`: what phones really send, for a venue to look at)."""
    folder = Path(tempfile.mkdtemp(prefix=time.strftime("%Y%m%d-%H%M%S-"), dir=keep))
    for path in upload.files.values():
        shutil.copy2(path, folder / path.name)
    answer = reply.body if reply.status == 200 else {"status": reply.status, "code": reply.code}
    (folder / "answer.json").write_text(json.dumps(answer, indent=1))
    return folder


def too_large(max_bytes: int) -> UploadError:
    return UploadError(
        413, "too_large", f"the upload is over {max_bytes / 1e6:g} MB (a 8 s sweep is 2-20 MB)"
    )


def _parser(content_type: str, upload: Upload) -> FormParser:
    def on_field(item: Field) -> None:
        name = _name(item.field_name)
        if name in FILE_FIELDS:  # the compass log may come as a text field (curl -F c=<file)
            path = upload.folder / f"{name}.part"
            path.write_bytes(item.value or b"")
            _keep(upload, name, path, "")
            return
        if name not in TEXT_FIELDS:
            raise ValueError(f"unknown field {name[:40]!r}")
        if len(item.value or b"") > MAX_TEXT_FIELD_BYTES:
            raise ValueError(f"field {name!r} is over {MAX_TEXT_FIELD_BYTES} bytes")
        upload.fields[name] = (item.value or b"").decode("utf-8", "replace")

    def on_file(item: File) -> None:
        name = _name(item.field_name)
        if name not in FILE_FIELDS:
            raise ValueError(f"unknown file field {name[:40]!r}")
        if item.in_memory:  # an empty file never reached the disk
            item.flush_to_disk()
        item.file_object.close()
        _keep(upload, name, Path(_name(item.actual_file_name)), _name(item.file_name))

    headers = {"Content-Type": content_type.encode("latin-1")}
    config = {
        "UPLOAD_DIR": str(upload.folder),
        "UPLOAD_DELETE_TMP": False,  # the folder is removed as a whole
        "MAX_MEMORY_FILE_SIZE": 0,
        "MAX_FIELDS": MAX_FIELDS,
        "MAX_FIELD_SIZE": MAX_FIELD_BYTES,
    }
    return create_form_parser(headers, on_field, on_file, config=config)


def _keep(upload: Upload, name: str, saved: Path, client_name: str) -> None:
    """Rename a saved part to a name of ours: the client's file name never reaches the file
    system, only its suffix when it is one we know."""
    if name in upload.files:
        raise ValueError(f"field {name!r} given twice")
    suffixes = VIDEO_SUFFIXES if name == "video" else COMPASS_SUFFIXES
    suffix = Path(client_name).suffix.lower()
    target = upload.folder / (name + (suffix if suffix in suffixes else ""))
    saved.replace(target)
    upload.files[name] = target
    upload.client_names[name] = display_name(client_name) or name


def display_name(name: str) -> str:
    """A client's file name as messages may show it: the last path part, printable, short."""
    base = re.split(r"[\\/]", name)[-1]
    return re.sub(r"[^\w.\- ]", "_", base)[:64]


def _name(raw: bytes | None) -> str:
    return (raw or b"").decode("utf-8", "replace")
