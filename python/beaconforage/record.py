"""Recordings: a run's frames every K steps in one compact file, and reading them back.

A recording is a zip file that `numpy.load` opens: `header.json` (format, version, seed,
every, the resolved scenario and the layout), `step.npy` and `pellets_delivered.npy` (one
entry per frame), and one array per column, `robots/NAME.npy` (frames x robots) and
`beacons/NAME.npy` (frames x beacons), with the dtypes of `beaconforage.snapshots`, and
`activity.npy` (frames x counts, named by the layout's `activity`). Entries
are deflated and carry no timestamps, so the same run gives the same bytes.

Example:
    >>> from beaconforage import load_scenario, run
    >>> from beaconforage.record import Recorder, read_recording
    >>> scenario = load_scenario("scenarios/validation.toml")
    >>> recorder = Recorder(scenario, seed=1, every=10)
    >>> result = run(scenario, 1, recorder=recorder)  # doctest: +SKIP
    >>> recorder.save("validation.bfrec")  # doctest: +SKIP
    >>> recording = read_recording("validation.bfrec")  # doctest: +SKIP
    >>> recording.frame(len(recording) - 1).pellets_delivered  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import io
import json
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from beaconforage.files import RECORDING_SUFFIX as SUFFIX
from beaconforage.files import atomic_file, looks_like_recording
from beaconforage.snapshots import BEACON_FIELDS, ROBOT_FIELDS, Frame, layout_message

if TYPE_CHECKING:
    from beaconforage._core import Simulation
    from beaconforage.scenario import Scenario

__all__ = [
    "FORMAT",
    "SUFFIX",
    "VERSION",
    "Recorder",
    "Recording",
    "RecordingError",
    "is_recording",
    "looks_like_recording",
    "read_recording",
]

FORMAT = "beaconforage-recording"
"""The `format` value in every recording's header."""

VERSION = 3
"""The recording format version this code writes; it reads every version up to it
(version 1 has no `activity`; before version 3 the layout has one `nest` and one `food`
and no walls)."""

_HEADER = "header.json"
_EPOCH = (1980, 1, 1, 0, 0, 0)  # zip's earliest date: no wall clock in the bytes


class RecordingError(ValueError):
    """A file that is not a recording this version can read; the message is one line."""


class Recorder:
    """Collects a run's frames every `every` steps (and the last) for `save`.

    Pass it to `beaconforage.run(..., recorder=...)`, or call `observe` after each
    `advance` of your own loop (`steps_to_next` says how far to advance). Frames go to
    temporary files as they are taken (removed with the recorder), so a long recording
    costs one frame of memory; `save` streams them into the recording.

    Args:
        scenario: The scenario being run, stored in the header (a plain dict for runs
            that are no scenario's, such as a real robot's, `beaconforage.robot`).
        seed: Its seed, likewise.
        every: Steps between frames (at least 1).
    """

    def __init__(self, scenario: Scenario | dict[str, Any], seed: int, every: int) -> None:
        if every < 1:
            raise ValueError(f"--record-every {every}: must be at least 1")
        self.scenario = scenario
        self.seed = seed
        self.every = every
        self.layout: dict[str, Any] | None = None
        self.frames = 0
        self.last_step: int | None = None
        self._spool: tempfile.TemporaryDirectory[str] | None = None
        self._columns: dict[str, _Column] = {}

    def steps_to_next(self, step: int) -> int:
        """Steps from `step` to the next frame due."""
        return self.every - step % self.every

    def observe(self, simulation: Simulation) -> None:
        """Take a frame if one is due now (every `every` steps, and at the last step)."""
        step = simulation.step
        due = step % self.every == 0 or simulation.finished
        if not due or self.last_step == step:
            return
        if self.layout is None:
            self.layout = layout_message(simulation.layout())
        self.add(Frame.from_snapshot(simulation.snapshot()))

    def add(self, frame: Frame) -> None:
        """Append `frame` to the recording's columns on disk.

        Raises:
            ValueError: If a column's length differs from the first frame's (the number of
                robots or beacons changed).
        """
        if self._spool is None:
            self._spool = tempfile.TemporaryDirectory(prefix="beaconforage-record-")
        for name, values in _frame_columns(frame):
            column = self._columns.get(name)
            if column is None:
                column = self._columns[name] = _Column(Path(self._spool.name) / f"{len(self._columns)}.raw", values)
            column.append(name, values)
        self.frames += 1
        self.last_step = frame.step

    def save(self, path: str | Path) -> None:
        """Write the recording to `path` atomically (never a partial file), streaming the
        frames from disk.

        Raises:
            ValueError: If nothing was recorded.
            OSError: If the file cannot be written.
        """
        if not self.frames or self.layout is None:
            raise ValueError("nothing recorded: observe() was never called")
        header = {
            "format": FORMAT,
            "version": VERSION,
            "seed": self.seed,
            "every": self.every,
            "frames": self.frames,
            "scenario": self.scenario if isinstance(self.scenario, dict) else self.scenario.to_core(),
            "layout": self.layout,
        }
        with atomic_file(path) as handle, zipfile.ZipFile(handle, "w") as archive:
            _write_entry(archive, _HEADER, json.dumps(header, sort_keys=True).encode())
            for name, column in self._columns.items():
                with archive.open(_entry(f"{name}.npy"), "w", force_zip64=True) as entry:
                    column.copy_to(entry, self.frames)


class _Column:
    """One array of a recording, a frame after another in a raw file of the spool, with
    the dtype and shape of its first frame."""

    def __init__(self, path: Path, first: np.ndarray) -> None:
        self.dtype, self.shape = first.dtype, first.shape
        self.file = open(path, "w+b")  # noqa: SIM115 - it lives as long as the recorder

    def append(self, name: str, values: np.ndarray) -> None:
        if values.shape != self.shape:
            group = name.split("/", 1)[0]
            raise ValueError(f"the number of {group} changed during the run")
        self.file.write(np.ascontiguousarray(values, dtype=self.dtype).tobytes())

    def copy_to(self, entry: Any, frames: int) -> None:
        """The column as a `.npy` array of shape (frames, ...)."""
        header = {"descr": np.lib.format.dtype_to_descr(self.dtype), "fortran_order": False, "shape": (frames, *self.shape)}
        np.lib.format.write_array_header_1_0(entry, header)
        self.file.flush()
        self.file.seek(0)
        shutil.copyfileobj(self.file, entry, 1 << 20)
        self.file.seek(0, io.SEEK_END)


def _frame_columns(frame: Frame) -> list[tuple[str, np.ndarray]]:
    """A frame's arrays under their names in the recording."""
    columns = [
        ("step", np.asarray(frame.step, dtype=np.int64)),
        ("pellets_delivered", np.asarray(frame.pellets_delivered, dtype=np.int64)),
        ("activity", np.asarray(frame.activity, dtype=np.int64)),
    ]
    for group, fields in (("robots", ROBOT_FIELDS), ("beacons", BEACON_FIELDS)):
        columns += [(f"{group}/{name}", np.asarray(getattr(frame, group)[name], dtype=dtype)) for name, dtype in fields.items()]
    return columns


def _entry(name: str) -> zipfile.ZipInfo:
    """A deflated zip entry with no timestamp of its own."""
    info = zipfile.ZipInfo(name, date_time=_EPOCH)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = 0o644 << 16
    return info


def _write_entry(archive: zipfile.ZipFile, name: str, data: bytes) -> None:
    archive.writestr(_entry(name), data)


@dataclasses.dataclass(frozen=True)
class Recording:
    """A recording read back: its header and every frame's columns.

    Attributes:
        path: Where it was read from.
        seed: The run's seed.
        every: Steps between frames.
        scenario: The resolved scenario as a plain dict (`Scenario.to_core()`).
        layout: The field and landmarks (`Simulation.layout()`, JSON-ready).
        steps: The step of each frame.
        pellets_delivered: Pellets delivered at each frame.
        robots: Arrays of shape (frames, robots), by `ROBOT_FIELDS` name.
        beacons: Arrays of shape (frames, beacons), by `BEACON_FIELDS` name.
        activity: Shape (frames, counts): what the robots did so far at each frame, one
            column per name in `layout["activity"]` (no columns before version 2).
    """

    path: Path
    seed: int
    every: int
    scenario: dict[str, Any]
    layout: dict[str, Any]
    steps: np.ndarray
    pellets_delivered: np.ndarray
    robots: dict[str, np.ndarray]
    beacons: dict[str, np.ndarray]
    activity: np.ndarray

    def __len__(self) -> int:
        return len(self.steps)

    def frame(self, index: int) -> Frame:
        """Frame number `index` (0 is the first)."""
        return Frame(
            step=int(self.steps[index]),
            pellets_delivered=int(self.pellets_delivered[index]),
            robots={name: values[index] for name, values in self.robots.items()},
            beacons={name: values[index] for name, values in self.beacons.items()},
            activity=self.activity[index],
        )

    def index_at(self, step: int) -> int:
        """The last frame taken at or before `step` (the first frame for earlier steps)."""
        return max(0, int(np.searchsorted(self.steps, step, side="right")) - 1)


def is_recording(path: str | Path) -> bool:
    """Whether `path` looks like a recording (a zip file with a recording header)."""
    try:
        with zipfile.ZipFile(path) as archive:
            return _HEADER in archive.namelist()
    except (OSError, zipfile.BadZipFile):
        return False


def read_recording(path: str | Path) -> Recording:
    """Read a recording written by `Recorder.save` (`beaconforage run --record`).

    Raises:
        RecordingError: If the file cannot be read or is not a recording of this version.
    """
    path = Path(path)
    try:
        if path.is_file() and path.stat().st_size == 0:
            raise RecordingError(f"{path}: damaged recording: the file is empty")
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
            if _HEADER not in names:
                raise RecordingError(f"{path}: not a beaconforage recording (no {_HEADER})")
            header = json.loads(archive.read(_HEADER))
            _check_header(path, header)
            arrays = {
                name.removesuffix(".npy"): _mapped_array(archive, name) for name in names if name.endswith(".npy")
            }
    except FileNotFoundError:
        raise RecordingError(f"{path}: cannot read: No such file or directory") from None
    except OSError as error:
        raise RecordingError(f"{path}: cannot read: {error.strerror or error}") from None
    except zipfile.BadZipFile:
        if looks_like_recording(path):
            raise RecordingError(f"{path}: damaged recording: not a complete zip file") from None
        raise RecordingError(f"{path}: not a beaconforage recording (not a zip file)") from None
    except (ValueError, KeyError, EOFError, zipfile.LargeZipFile) as error:
        if isinstance(error, RecordingError):
            raise
        raise RecordingError(f"{path}: damaged recording: {error}") from None
    frames = int(header["frames"])
    if frames < 1:
        raise RecordingError(f"{path}: damaged recording: it has no frames")
    expected = ["step", "pellets_delivered"] + [f"robots/{n}" for n in ROBOT_FIELDS] + [
        f"beacons/{n}" for n in BEACON_FIELDS
    ]
    if header["version"] >= 2:
        expected.append("activity")
    else:
        arrays["activity"] = np.zeros((frames, 0), dtype=np.int64)
    for name in expected:
        if name not in arrays:
            raise RecordingError(f"{path}: damaged recording: {name}.npy is missing")
        if len(arrays[name]) != frames:
            raise RecordingError(
                f"{path}: damaged recording: {name}.npy has {len(arrays[name])} frames, "
                f"the header says {frames}"
            )
    return Recording(
        path=path,
        seed=int(header["seed"]),
        every=int(header["every"]),
        scenario=header["scenario"],
        layout=_layout_of_version(header["layout"], header["version"]),
        steps=arrays["step"],
        pellets_delivered=arrays["pellets_delivered"],
        robots={name: arrays[f"robots/{name}"] for name in ROBOT_FIELDS},
        beacons={name: arrays[f"beacons/{name}"] for name in BEACON_FIELDS},
        activity=arrays["activity"],
    )


def _layout_of_version(layout: dict[str, Any], version: int) -> dict[str, Any]:
    """A recording's layout as this version names it: before version 3, the one nest and
    the one food become lists of one, in a field without walls."""
    if version >= 3:
        return layout
    upgraded = {key: value for key, value in layout.items() if key not in ("nest", "food")}
    return {**upgraded, "nests": [layout["nest"]], "foods": [layout["food"]], "walls": [], "solid_walls": []}


def _mapped_array(archive: zipfile.ZipFile, name: str) -> np.ndarray:
    """An entry's array, unpacked to a temporary file and mapped from it, which is unlinked
    at once: frames are read from disk as they are used, so a long recording costs no
    memory until drawn or replayed (the mapping outlives the file's name)."""
    with tempfile.TemporaryDirectory(prefix="beaconforage-recording-") as directory:
        unpacked = Path(directory) / "array.npy"
        with archive.open(name) as entry, open(unpacked, "wb") as file:
            shutil.copyfileobj(entry, file, 1 << 20)
        return np.load(unpacked, mmap_mode="r", allow_pickle=False)


def _check_header(path: Path, header: Any) -> None:
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise RecordingError(f"{path}: not a beaconforage recording (header format is not {FORMAT!r})")
    version = header.get("version")
    if not isinstance(version, int) or version > VERSION:
        raise RecordingError(
            f"{path}: recording format version {version} is newer than this beaconforage reads ({VERSION})"
        )
    for key in ("seed", "every", "frames", "scenario", "layout"):
        if key not in header:
            raise RecordingError(f"{path}: damaged recording: header has no {key!r}")
