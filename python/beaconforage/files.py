"""Result files: written so that nothing is ever half written, and known by their content.

Light on purpose (pyarrow is loaded only to write Parquet): every command imports it."""

from __future__ import annotations

import contextlib
import os
import secrets
import string
import sys
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import BinaryIO

__all__ = [
    "RECORDING_SUFFIX",
    "atomic_file",
    "csv_bytes",
    "format_by_extension",
    "looks_like_recording",
    "parquet_bytes",
    "read_key_file",
    "write_atomically",
]

RECORDING_SUFFIX = ".bfrec"
"""The file name ending of recordings (`run --record run.bfrec`)."""

_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a zip's first entry, or an empty zip


def looks_like_recording(path: str | Path) -> bool:
    """Whether `path` is meant as a recording, by its content (a zip file's magic bytes)
    or its name (`.bfrec`): a damaged one is still not a scenario."""
    path = Path(path)
    if path.suffix.lower() == RECORDING_SUFFIX:
        return True
    try:
        with open(path, "rb") as handle:
            return handle.read(4) in _ZIP_MAGIC
    except OSError:
        return False


def format_by_extension(path: str | Path, formats: dict[str, str], what: str) -> str:
    """The format `formats` gives the extension of `path` (`{".csv": "csv", ...}`).

    Raises:
        ValueError: For any other extension, naming the file and the choices.
    """
    suffix = Path(path).suffix.lower()
    if suffix not in formats:
        raise ValueError(f"{path}: unknown {what} format '{suffix}' (use {' or '.join(formats)})")
    return formats[suffix]


def parquet_bytes(columns: Mapping[str, Sequence[int | float | str]]) -> bytes:
    """`columns` (name -> values, in order) as a Parquet file: Python ints as int64,
    floats as float64, strings as large strings. No pandas and no metadata: the bytes depend
    only on the data."""
    import pyarrow as pa  # here: a command that writes no Parquet does not load it
    import pyarrow.parquet as pq

    table = pa.table({name: pa.array(values, type=_arrow_type(values)) for name, values in columns.items()})
    sink = pa.BufferOutputStream()
    # Files of a few rows: dictionaries, statistics and compression cost more time than
    # they save space (a sweep writes thousands).
    pq.write_table(table, sink, compression="none", use_dictionary=False, write_statistics=False)
    return sink.getvalue().to_pybytes()


def _arrow_type(values: Sequence[int | float | str]) -> object:
    import pyarrow as pa

    first = values[0] if len(values) else 0
    if isinstance(first, str):
        return pa.large_string()  # as pandas gave it: files written before read the same
    return pa.float64() if isinstance(first, float) else pa.int64()


def csv_bytes(columns: Mapping[str, Sequence[int]]) -> bytes:
    """Integer `columns` as CSV: a header, then one line per row, `\n` line ends."""
    names = list(columns)
    lines = [",".join(names)] + [",".join(map(str, row)) for row in zip(*(columns[n] for n in names))]
    return ("\n".join(lines) + "\n").encode()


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
    if path.exists() and not path.is_file():  # a rename into place would replace /dev/null itself
        raise OSError(f"{path}: cannot write: not a plain file")
    # Not tempfile.NamedTemporaryFile: it would give only the unique name. The two syncs
    # (the file's, and the directory's after the rename) are what makes this durable, and
    # tempfile does neither.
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


def read_key_file(path: Path, label: str) -> bytes:
    """The swarm key in `path`: 64 hex digits (32 bytes), whitespace around them allowed,
    as `openssl rand -hex 32` or `python3 -c 'import secrets; print(secrets.token_hex(32))'`
    write it. `label` names where the path was given (`--key-file`, `robot.toml:
    motes.key_file`) in messages.

    Raises:
        ValueError: If the file cannot be read or holds anything but a key.
    """
    try:
        text = path.read_bytes().decode("ascii", errors="replace").strip()
    except FileNotFoundError:
        raise ValueError(f"{label} {path}: no such file") from None
    except OSError as error:
        raise ValueError(f"{label} {path}: {error.strerror or error}") from None
    if len(text) != 64 or any(digit not in string.hexdigits for digit in text):
        raise ValueError(f"{label} {path}: must hold a swarm key as 64 hex digits (32 bytes), nothing else")
    if path.stat().st_mode & 0o077:
        print(f"warning: {label} {path}: other users can read the swarm key (chmod 600 {path})", file=sys.stderr)
    return bytes.fromhex(text)
