"""Local paths and URIs (``s3://``, ``gs://``, ...) through pyarrow's filesystems.

Every write is atomic: locally a temp file in the same folder and ``os.replace``;
on an object store a single whole-object upload (readers see the old object or
the new one, never a part).
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import TYPE_CHECKING

from rsp_rllib.experiments.files import atomic_write_bytes

if TYPE_CHECKING:  # pandas loads only where a frame is written.
    import pandas as pd


def is_uri(path: str) -> bool:
    """Whether ``path`` is a URI (``scheme://...``) rather than a local path."""
    return "://" in str(path)


def absolute(path: str | os.PathLike) -> str:
    """A URI unchanged; a local path made absolute (Tune needs one)."""
    path = str(path)
    return path if is_uri(path) else str(Path(path).expanduser().resolve())


def join(base: str, *parts: str) -> str:
    """``base/part/...`` for a local path or a URI."""
    if is_uri(base):
        return "/".join([base.rstrip("/"), *parts])
    return str(Path(base, *parts))


def _fs(path: str):
    from pyarrow import fs

    return fs.FileSystem.from_uri(path)


def read_text(path: str) -> str:
    """The text at ``path``; FileNotFoundError if there is none."""
    if not is_uri(path):
        return Path(path).read_text()
    filesystem, p = _fs(path)
    from pyarrow import fs

    if filesystem.get_file_info(p).type == fs.FileType.NotFound:
        raise FileNotFoundError(path)
    with filesystem.open_input_stream(p) as f:
        return f.read().decode()


def list_dir(path: str) -> list[str]:
    """The paths of the entries directly under the folder ``path`` (a local path or
    a URI), sorted; [] if there is no such folder."""
    if not is_uri(path):
        folder = Path(path)
        return sorted(str(p) for p in folder.iterdir()) if folder.is_dir() else []
    filesystem, p = _fs(path)
    from pyarrow import fs

    if filesystem.get_file_info(p).type != fs.FileType.Directory:
        return []
    infos = filesystem.get_file_info(fs.FileSelector(p, recursive=False))
    return sorted(join(path, info.base_name) for info in infos)


def write_bytes(path: str, data: bytes) -> None:
    """Writes ``data`` to ``path`` atomically."""
    if not is_uri(path):
        atomic_write_bytes(path, data)
        return
    filesystem, p = _fs(path)
    filesystem.create_dir(p.rsplit("/", 1)[0], recursive=True)
    with filesystem.open_output_stream(p) as f:
        f.write(data)


def write_text(path: str, text: str) -> None:
    """Writes ``text`` to ``path`` atomically."""
    write_bytes(path, text.encode())


def write_parquet(df: pd.DataFrame, path: str, schema=None) -> None:
    """``df`` as one Parquet file at ``path``, atomically (with ``schema``)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(df, schema=schema, preserve_index=False)
    buf = io.BytesIO()
    pq.write_table(table, buf)
    write_bytes(path, buf.getvalue())
