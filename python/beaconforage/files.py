"""Writing result files so that nothing is ever half written."""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

__all__ = ["atomic_file", "format_by_extension", "parquet_bytes", "write_atomically"]


def format_by_extension(path: str | Path, formats: dict[str, str], what: str) -> str:
    """The format `formats` gives the extension of `path` (`{".csv": "csv", ...}`).

    Raises:
        ValueError: For any other extension, naming the file and the choices.
    """
    suffix = Path(path).suffix.lower()
    if suffix not in formats:
        raise ValueError(f"{path}: unknown {what} format '{suffix}' (use {' or '.join(formats)})")
    return formats[suffix]


def parquet_bytes(frame: pd.DataFrame) -> bytes:
    """`frame` as a Parquet file. Without pandas' metadata, the bytes depend only on the
    data, not on the pandas version."""
    table = pa.Table.from_pandas(frame, preserve_index=False).replace_schema_metadata(None)
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return sink.getvalue().to_pybytes()


def write_atomically(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` through a temporary file beside it: `path` is then the old
    file, the new one, or absent, never partial, whatever interrupts the write.

    Raises:
        OSError: If the directory does not exist or cannot be written (a full disk, no
            permission); its message names `path`, not the temporary file.
    """
    with atomic_file(path) as handle:
        handle.write(data)


@contextlib.contextmanager
def atomic_file(path: str | Path) -> Iterator[BinaryIO]:
    """A file to write `path`'s new contents into, as a stream: it replaces `path` only
    when the block ends without an error, so `path` is never partial (see
    `write_atomically`).

    Raises:
        OSError: As for `write_atomically`.
    """
    path = Path(path)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        try:
            with open(temporary, "xb") as handle:
                yield handle
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(temporary, path)
            # The rename itself reaches the disk only with the directory.
            directory = os.open(path.parent, os.O_RDONLY)
            try:
                os.fsync(directory)
            finally:
                os.close(directory)
        except BaseException:
            temporary.unlink(missing_ok=True)
            raise
    except OSError as error:
        failure = OSError(f"{path}: cannot write: {error.strerror or error}")
        failure.errno = error.errno
        raise failure from None
