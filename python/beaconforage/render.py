"""Pictures of a run without a browser: one frame as PNG, many as GIF or MP4.

The drawing is the browser viewer's (`viewer/static/viewer.js`): the field and its walls,
an optional pheromone heat layer, the network's edges (deployed beacons within beacon
range of each other), beacons styled by status, nest and food, and robots coloured by
mode with a heading mark, a food pellet or a carried beacon. Colours and sizes are shared
through `style.STYLE`, which the page also receives.

matplotlib is driven through `Figure` and the Agg canvas only (no pyplot, no display);
drawing reads frames and never touches the model or its randomness.

Example:
    >>> from beaconforage.record import read_recording
    >>> from beaconforage.render import render_recording
    >>> render_recording(read_recording("run.bfrec"), "run.mp4", every=100)  # doctest: +SKIP
"""

from __future__ import annotations

import collections
import io
import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib
import matplotlib.colors
import matplotlib.patheffects
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Polygon, Rectangle

from beaconforage.files import format_by_extension, write_atomically
from beaconforage.run import PHEROMONES
from beaconforage.snapshots import KIND_REGULAR, STEPS_PER_HOUR, Frame, landmark_radii, layout_message
from beaconforage.style import STYLE

if TYPE_CHECKING:
    from beaconforage._core import Simulation
    from beaconforage.record import Recording
    from beaconforage.scenario import Scenario

__all__ = [
    "OUTPUT_KINDS",
    "FrameDrawing",
    "every_kth",
    "heat_grid",
    "heat_image",
    "network_edges",
    "output_kind",
    "render_frames",
    "render_recording",
    "render_scenario",
]

OUTPUT_KINDS: dict[str, str] = {".png": "png", ".gif": "gif", ".mp4": "mp4"}
"""Picture formats by file extension."""

def output_kind(path: str | Path) -> str:
    """The picture format (`png`, `gif` or `mp4`) for a file, from its extension.

    Raises:
        ValueError: For any other extension.
    """
    return format_by_extension(path, OUTPUT_KINDS, "picture")


def beacon_radius(layout: dict[str, Any]) -> float:
    """How big a beacon is drawn: a little smaller than a robot, never too small to see."""
    return max(0.8 * layout["robot_radius"], 0.006 * max(layout["width"], layout["height"]))


def heat_grid(
    layout: dict[str, Any], frame: Frame, pheromone: str, cells: int = 128
) -> np.ndarray:
    """A pheromone's heat over the field, from 0 to 1, shape (rows, columns), row 0 at y = 0.

    Each deployed beacon in the field spreads its value, relative to the largest in the
    frame (the magnitude for the negative WANDERING), as a Gaussian of width
    `heat_sigma` x beacon range; the heat at a point is the strongest beacon's there.
    """
    width, height = layout["width"], layout["height"]
    columns = max(1, round(cells * width / max(width, height)))
    rows = max(1, round(cells * height / max(width, height)))
    grid = np.zeros((rows, columns))
    beacons = frame.beacons
    shown = frame.in_field & beacons["deployed"]
    values = np.abs(beacons[pheromone][shown].astype(np.float64))
    if not len(values) or values.max() <= 0:
        return grid
    weights = values / values.max()
    xs = (np.arange(columns) + 0.5) * width / columns
    ys = (np.arange(rows) + 0.5) * height / rows
    sigma = STYLE["heat_sigma"] * layout["beacon_range"]
    for x, y, weight in zip(beacons["x"][shown], beacons["y"][shown], weights, strict=True):
        if weight <= 0:
            continue
        along_x = np.exp(-((xs - x) ** 2) / (2 * sigma**2))
        along_y = np.exp(-((ys - y) ** 2) / (2 * sigma**2))
        np.maximum(grid, weight * np.outer(along_y, along_x), out=grid)
    return grid


def heat_image(layout: dict[str, Any], frame: Frame, pheromones: Sequence[str]) -> np.ndarray:
    """The heat layers `pheromones` as one RGBA image (rows, columns, 4), row 0 at y = 0:
    each point in the colour of the layer strongest there, so that layers never blend into
    a muddy mix; its opacity is that layer's heat."""
    grids = np.stack([heat_grid(layout, frame, name) for name in pheromones])
    strongest = grids.argmax(axis=0)
    colours = np.array([matplotlib.colors.to_rgb(STYLE["heat"][name]) for name in pheromones])
    rgba = np.zeros((*grids.shape[1:], 4))
    rgba[..., :3] = colours[strongest]
    rgba[..., 3] = grids.max(axis=0) * STYLE["heat_alpha"]
    return rgba


def network_edges(layout: dict[str, Any], frame: Frame) -> list[tuple[int, int]]:
    """Pairs of deployed beacons in the field within beacon range of each other."""
    beacons = frame.beacons
    ids = np.flatnonzero(frame.in_field & beacons["deployed"])
    xs = beacons["x"][ids].astype(np.float64)
    ys = beacons["y"][ids].astype(np.float64)
    close = np.hypot(xs[:, None] - xs[None, :], ys[:, None] - ys[None, :]) <= layout["beacon_range"]
    first, second = np.nonzero(np.triu(close, k=1))
    return [(int(ids[a]), int(ids[b])) for a, b in zip(first, second, strict=True)]


def time_label(step: int) -> str:
    """`step 4000 (1 h 15 min)`: steps and the robots' time (3,200 steps an hour)."""
    minutes = step * 60 // STEPS_PER_HOUR
    return f"step {step} ({minutes // 60} h {minutes % 60:02d} min)"


class FrameDrawing:
    """A figure sized for a layout, redrawn for one frame after another.

    Args:
        layout: `Simulation.layout()` or a recording's layout.
        title: Shown above the field, before the step and pellets.
        pheromones: Heat layers to draw (names from `PHEROMONES`).
        width: Picture width in pixels; the height follows the field's aspect. Both are
            rounded to multiples of 16 so that video encoders take them as they are.
    """

    def __init__(
        self,
        layout: dict[str, Any],
        title: str = "",
        pheromones: Iterable[str] = (),
        width: int = 800,
    ) -> None:
        self.layout = layout
        self.title = title
        self.pheromones = tuple(pheromones)
        for name in self.pheromones:
            if name not in PHEROMONES:
                raise ValueError(f"--pheromone {name}: unknown pheromone (use {', '.join(PHEROMONES)})")
        dpi = 100
        field_w, field_h = layout["width"], layout["height"]
        margin = 0.03  # of the width, around the field
        header, footer = 0.06, 0.045  # of the width, above and below
        pixels_w = max(16, _multiple_of_16(width))
        inner = pixels_w * (1 - 2 * margin)
        pixels_h = _multiple_of_16(inner * field_h / field_w + pixels_w * (header + footer + margin))
        self.figure = Figure(figsize=(pixels_w / dpi, pixels_h / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.figure)
        self.figure.patch.set_facecolor("white")
        bottom = (pixels_w * (footer + margin / 2)) / pixels_h
        top = 1 - pixels_w * header / pixels_h
        self.axes = self.figure.add_axes((margin, bottom, 1 - 2 * margin, top - bottom))
        self.header_y = 1 - pixels_w * header * 0.5 / pixels_h
        self.footer_y = pixels_w * footer * 0.45 / pixels_h
        self.size = (pixels_w, pixels_h)
        self.header = self.figure.text(0.5, self.header_y, "", ha="center", va="center", fontsize=12)
        self._draw_legend()

    def draw(self, frame: Frame) -> None:
        """Draw `frame`, replacing what was drawn before."""
        layout, axes = self.layout, self.axes
        width, height = layout["width"], layout["height"]
        axes.clear()
        axes.set_xlim(0, width)
        axes.set_ylim(0, height)
        axes.set_aspect("equal")
        axes.set_axis_off()
        axes.add_patch(
            Rectangle((0, 0), width, height, facecolor=STYLE["background"], edgecolor=STYLE["wall"], linewidth=3, zorder=0)
        )
        if self.pheromones:
            self._draw_heat(frame)
        self._draw_walls()
        self._draw_edges(frame)
        self._draw_beacons(frame)
        self._draw_landmarks(frame)
        self._draw_robots(frame)
        headline = f"{self.title}  ·  " if self.title else ""
        self.header.set_text(f"{headline}{time_label(frame.step)}  ·  {frame.pellets_delivered} pellets delivered")

    def rgb(self) -> np.ndarray:
        """The drawn picture as an array of shape (height, width, 3), uint8."""
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[:, :, :3].copy()

    def png(self) -> bytes:
        """The drawn picture as PNG bytes."""
        buffer = io.BytesIO()
        # No Software entry: the bytes depend on the picture only.
        self.figure.savefig(buffer, format="png", dpi=self.figure.dpi, metadata={"Software": None})
        return buffer.getvalue()

    def _draw_heat(self, frame: Frame) -> None:
        rgba = heat_image(self.layout, frame, self.pheromones)
        extent = (0, self.layout["width"], 0, self.layout["height"])
        self.axes.imshow(rgba, origin="lower", extent=extent, interpolation="bilinear", zorder=1)

    def _draw_edges(self, frame: Frame) -> None:
        xs, ys = frame.beacons["x"], frame.beacons["y"]
        segments = [((xs[a], ys[a]), (xs[b], ys[b])) for a, b in network_edges(self.layout, frame)]
        if segments:
            lines = LineCollection(
                segments, colors=STYLE["edge"], alpha=STYLE["edge_alpha"], linewidths=0.8, zorder=2
            )
            self.axes.add_collection(lines)

    def _draw_beacons(self, frame: Frame) -> None:
        beacons = frame.beacons
        radius = beacon_radius(self.layout)
        regular = frame.in_field & (beacons["kind"] == KIND_REGULAR)
        for index in np.flatnonzero(regular):
            deployed = bool(beacons["deployed"][index])
            disused = deployed and bool(beacons["disused"][index])
            locked = beacons["lock"][index] >= 0
            centre = (beacons["x"][index], beacons["y"][index])
            if deployed:
                patch = Circle(centre, radius, facecolor=STYLE["beacon_deployed"], edgecolor="none")
            else:
                patch = Circle(centre, radius, facecolor="white", edgecolor=STYLE["beacon_inactive"], linewidth=1.2)
            if disused:
                patch.set_facecolor(STYLE["beacon_disused"])
            patch.set_zorder(3)
            self.axes.add_patch(patch)
            if locked:
                ring = Circle(centre, radius * 1.6, facecolor="none", edgecolor=STYLE["beacon_locked"], linewidth=1.0, zorder=3)
                self.axes.add_patch(ring)

    def _draw_walls(self) -> None:
        """The walls inside the field: solid polygons filled, every piece a thick line."""
        for polygon in self.layout["solid_walls"]:
            self.axes.add_patch(Polygon(polygon, closed=True, facecolor=STYLE["wall"], edgecolor="none", zorder=2))
        pieces = [((x1, y1), (x2, y2)) for x1, y1, x2, y2 in self.layout["walls"]]
        if pieces:
            self.axes.add_collection(LineCollection(pieces, colors=STYLE["wall"], linewidths=3, capstyle="round", zorder=2))

    def _draw_landmarks(self, frame: Frame) -> None:
        # Where the frame's landmark beacons are (a food source may move), with the layout's radii.
        nests = len(self.layout["nests"])
        for index, radius in enumerate(landmark_radii(self.layout)):
            name = "nest" if index < nests else "food"
            x, y = frame.beacons["x"][index], frame.beacons["y"][index]
            self.axes.add_patch(Circle((x, y), radius, facecolor=STYLE[name], edgecolor="none", alpha=0.85, zorder=4))
            # Over the robots that crowd it (zorder 8), on a white halo.
            label = self.axes.annotate(
                name, (x, y + radius), xytext=(0, 3), textcoords="offset points", ha="center", va="bottom",
                fontsize=9, fontweight="bold", color=STYLE[name], zorder=8,
            )
            label.set_path_effects([matplotlib.patheffects.withStroke(linewidth=2.5, foreground="white")])

    def _draw_robots(self, frame: Frame) -> None:
        # Robots not yet released wait inside the nest: they are not drawn in the field.
        robots = {name: values[frame.robots["released"]] for name, values in frame.robots.items()}
        if not len(robots["x"]):
            return
        radius = self.layout["robot_radius"]
        xs, ys = robots["x"].astype(np.float64), robots["y"].astype(np.float64)
        headings = robots["heading"].astype(np.float64)
        along = np.column_stack((np.cos(headings), np.sin(headings)))
        centres = np.column_stack((xs, ys))
        colours = np.where(robots["ferrying"], STYLE["robot_ferrying"], STYLE["robot_foraging"])
        bodies = [Circle((x, y), radius) for x, y in centres]
        self.axes.add_collection(
            PatchCollection(bodies, facecolors=colours, edgecolors=STYLE["robot_edge"], linewidths=0.5, zorder=5)
        )
        # The heading: a tick from the centre out past the rim, so it shows on small robots.
        segments = np.stack((centres, centres + STYLE["heading_length"] * radius * along), axis=1)
        self.axes.add_collection(LineCollection(segments, colors=STYLE["robot_edge"], linewidths=1.0, zorder=6))
        food = robots["food"]
        if food.any():
            # A small pellet: the body's colour still reads around it.
            pellets = [Circle((x, y), radius * STYLE["pellet_radius"]) for x, y in centres[food]]
            self.axes.add_collection(PatchCollection(pellets, facecolors=STYLE["food"], edgecolors="none", zorder=7))
        carrying = robots["beacons_carried"] > 0
        if carrying.any():
            # A carried beacon rides at the robot's back.
            side = radius * 0.8
            backs = centres[carrying] - radius * along[carrying]
            squares = [Rectangle((x - side / 2, y - side / 2), side, side) for x, y in backs]
            self.axes.add_collection(
                PatchCollection(squares, facecolors=STYLE["beacon_deployed"], edgecolors="white", linewidths=0.3, zorder=7)
            )

    def _draw_legend(self) -> None:
        def mark(marker: str, face: str, edge: str = "none", size: float = 7) -> Line2D:
            return Line2D([], [], linestyle="none", marker=marker, markersize=size, markerfacecolor=face, markeredgecolor=edge)

        entries = [
            (mark("o", STYLE["robot_foraging"], STYLE["robot_edge"]), "robot, foraging"),
            (mark("o", STYLE["robot_ferrying"], STYLE["robot_edge"]), "robot, ferrying"),
            (mark("o", STYLE["food"], size=5), "food carried"),
            (mark("s", STYLE["beacon_deployed"], size=5), "beacon carried"),
            (mark("o", STYLE["beacon_deployed"]), "deployed"),
            (mark("o", "white", STYLE["beacon_inactive"]), "inactive"),
            (mark("o", STYLE["beacon_disused"]), "disused"),
            (mark("o", "none", STYLE["beacon_locked"], size=9), "locked"),
        ]
        handles, labels = zip(*entries, strict=True)
        self.figure.legend(
            handles, labels, loc="center", bbox_to_anchor=(0.5, self.footer_y), ncol=len(entries),
            frameon=False, fontsize=8, handletextpad=0.2, columnspacing=1.0, handlelength=1.0,
        )


def _multiple_of_16(value: float) -> int:
    return max(16, math.ceil(value / 16.0) * 16)


def render_frames(
    layout: dict[str, Any],
    frames: Iterable[Frame],
    out: str | Path,
    *,
    title: str = "",
    pheromones: Iterable[str] = (),
    fps: int = 20,
    width: int = 800,
) -> int:
    """Draw `frames` into `out` (`.png`: the last frame; `.gif`, `.mp4`: all of them).

    The file is written atomically, once complete.

    Returns:
        The number of frames drawn into the file.

    Raises:
        ValueError: For an unknown extension or an empty `frames`.
        OSError: If the file cannot be written.
    """
    out = Path(out)
    kind = output_kind(out)
    if not out.parent.is_dir():
        raise FileNotFoundError(f"{out}: directory {out.parent} does not exist")
    drawing = FrameDrawing(layout, title, pheromones, width)
    if kind == "png":
        last = collections.deque(frames, maxlen=1)  # a recording's frames are read once, in order
        if not last:
            raise ValueError(f"{out}: no frames to draw")
        drawing.draw(last[0])
        write_atomically(out, drawing.png())
        return 1
    pictures = _pictures(drawing, frames)
    data, count = (_gif_bytes if kind == "gif" else _mp4_bytes)(pictures, fps)
    if count == 0:
        raise ValueError(f"{out}: no frames to draw")
    write_atomically(out, data)
    return count


def _pictures(drawing: FrameDrawing, frames: Iterable[Frame]) -> Iterator[np.ndarray]:
    for frame in frames:
        drawing.draw(frame)
        yield drawing.rgb()


def _gif_bytes(pictures: Iterator[np.ndarray], fps: int) -> tuple[bytes, int]:
    from PIL import Image

    images = [Image.fromarray(picture).quantize(colors=128, dither=Image.Dither.NONE) for picture in pictures]
    if not images:
        return b"", 0
    buffer = io.BytesIO()
    images[0].save(
        buffer, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0
    )
    return buffer.getvalue(), len(images)


def _mp4_bytes(pictures: Iterator[np.ndarray], fps: int) -> tuple[bytes, int]:
    import tempfile

    import imageio.v2 as imageio

    # ffmpeg writes to a path; the result is then written atomically to the real one.
    with tempfile.TemporaryDirectory(prefix="beaconforage-render-") as directory:
        path = Path(directory) / "video.mp4"
        count = 0
        writer = imageio.get_writer(
            path, format="FFMPEG", fps=fps, codec="libx264", quality=7, macro_block_size=16,
            pixelformat="yuv420p", ffmpeg_log_level="error",
        )
        try:
            for picture in pictures:
                writer.append_data(picture)
                count += 1
        finally:
            writer.close()
        return (path.read_bytes() if count else b""), count


def every_kth(frames: Iterable[Frame], every: int) -> Iterator[Frame]:
    """The first frame in each run of `every` steps (those at multiples of `every` when
    there are such frames), and the last frame."""
    bucket: int | None = None
    pending: Frame | None = None
    for frame in frames:
        if frame.step // every != bucket:
            bucket, pending = frame.step // every, None
            yield frame
        else:
            pending = frame
    if pending is not None:
        yield pending


def render_scenario(
    scenario: Scenario,
    seed: int,
    out: str | Path,
    every: int = 100,
    step: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    **options: Any,
) -> int:
    """Run `scenario` with `seed` and draw it into `out`.

    A `.png` gets one frame: at `step`, or the last. A `.gif` or `.mp4` gets a frame
    every `every` steps and the last. `options` go to `render_frames`. The run is the same
    as `beaconforage run` of the same scenario and seed: drawing only reads it.

    Returns:
        The number of frames drawn.

    Raises:
        ValueError: For an unknown extension, a `step` outside the run, or a `step` with a
            video (`step` picks one picture).
    """
    import beaconforage._core as core

    kind = output_kind(out)
    if step is not None and kind != "png":
        raise ValueError(f"--step {step} picks one picture: use it with a .png --out")
    if step is not None and not 0 <= step <= scenario.steps:
        raise ValueError(f"--step {step}: outside the run (0 to {scenario.steps})")
    simulation = core.Simulation(scenario.to_core(), seed)
    layout = layout_message(simulation.layout())
    if kind == "png":
        frames: Iterable[Frame] = [_advance_to(simulation, scenario.steps if step is None else step, progress)]
    else:
        frames = _every_steps(simulation, every, progress)
    return render_frames(layout, frames, out, title=f"{scenario.name}, seed {seed}", **options)


def render_recording(
    recording: Recording,
    out: str | Path,
    every: int | None = None,
    step: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    **options: Any,
) -> int:
    """Draw a recording into `out`: for `.png` the frame at `step` (the last taken at or
    before it) or the last; for `.gif` or `.mp4` its frames, or only the first in each
    `every` steps and the last. `progress(done, total)` is called with the recording's
    frames read so far.

    Returns:
        The number of frames drawn.
    """
    kind = output_kind(out)
    if step is not None and kind != "png":
        raise ValueError(f"--step {step} picks one picture: use it with a .png --out")
    if kind == "png":
        index = len(recording) - 1 if step is None else recording.index_at(step)
        frames: Iterable[Frame] = [recording.frame(index)]
    else:
        frames = _read_frames(recording, progress)
        if every is not None:
            frames = every_kth(frames, every)
    title = f"{recording.scenario.get('name', 'recording')}, seed {recording.seed}"
    return render_frames(recording.layout, frames, out, title=title, **options)


def _read_frames(recording: Recording, progress: Callable[[int, int], None] | None) -> Iterator[Frame]:
    for index in range(len(recording)):
        yield recording.frame(index)
        if progress is not None:
            progress(index + 1, len(recording))


def _advance_to(simulation: Simulation, step: int, progress: Callable[[int, int], None] | None) -> Frame:
    chunk = max(1, step // 100)
    while simulation.step < step:
        simulation.advance(min(chunk, step - simulation.step))
        if progress is not None:
            progress(simulation.step, step)
    return Frame.from_snapshot(simulation.snapshot())


def _every_steps(
    simulation: Simulation, every: int, progress: Callable[[int, int], None] | None
) -> Iterator[Frame]:
    yield Frame.from_snapshot(simulation.snapshot())
    while not simulation.finished:
        simulation.advance(every - simulation.step % every)
        if progress is not None:
            progress(simulation.step, simulation.total_steps)
        yield Frame.from_snapshot(simulation.snapshot())
