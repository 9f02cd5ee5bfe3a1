"""Camera calibration for the robot's camera: its intrinsics (focal lengths, principal
point, lens distortion) from pictures of a chessboard, by OpenCV's calibration (Zhang's
method). `beaconforage camera calibrate PICTURES... --board 9x6 --square 25` runs it.

How to take the pictures (docs/camera.md): print a chessboard, glue it flat, and take 15
to 30 pictures with the robot's camera at its working resolution, the board filling a
good part of the frame, tilted up to about 45 degrees in every direction and seen in
every part of the picture, corners included.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["Calibration", "calibrate", "render_chessboard"]


@dataclasses.dataclass(frozen=True)
class Calibration:
    """What calibration found.

    Attributes:
        width, height: The pictures' size, pixels.
        fx, fy, cx, cy: The pinhole's focal lengths and principal point, pixels.
        distortion: OpenCV's k1, k2, p1, p2, k3.
        rms: The root-mean-square reprojection error, pixels (under 0.5 is good).
        used: The pictures in which the whole board was found.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...]
    rms: float
    used: tuple[str, ...]

    def toml(self) -> str:
        """The `[camera]` table of robot.toml."""
        numbers = ", ".join(f"{k:.6g}" for k in self.distortion)
        return (
            "[camera]\n"
            f"width = {self.width}\nheight = {self.height}\n"
            f"fx = {self.fx:.2f}\nfy = {self.fy:.2f}\ncx = {self.cx:.2f}\ncy = {self.cy:.2f}\n"
            f"distortion = [{numbers}]  # k1, k2, p1, p2, k3 (OpenCV)\n"
            f"# reprojection error {self.rms:.3f} px over {len(self.used)} pictures\n"
        )


def calibrate(pictures: Sequence[str | Path], columns: int, rows: int, square: float) -> Calibration:
    """Calibrate from pictures of a chessboard with `columns` x `rows` inner corners and
    squares of side `square` (any unit; only the pictures' geometry matters).

    Raises:
        ValueError: If a picture cannot be read, the pictures differ in size, or fewer
            than 5 show the whole board; the message names the pictures.
    """
    import cv2
    import numpy as np

    if columns < 2 or rows < 2 or not square > 0:
        raise ValueError(f"--board {columns}x{rows} --square {square}: at least 2 x 2 inner corners and a positive square")
    board = np.zeros((rows * columns, 3), np.float32)
    board[:, :2] = np.mgrid[0:columns, 0:rows].T.reshape(-1, 2) * square
    found_points, image_points, used, size = [], [], [], None
    for picture in map(Path, pictures):
        gray = cv2.imread(str(picture), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise ValueError(f"{picture}: not a picture that can be read")
        if size is not None and gray.shape[::-1] != size:
            raise ValueError(f"{picture}: {gray.shape[1]} x {gray.shape[0]} pixels, the others {size[0]} x {size[1]}")
        size = gray.shape[::-1]
        ok, corners = cv2.findChessboardCorners(gray, (columns, rows), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not ok:
            continue
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)
        found_points.append(board)
        image_points.append(corners)
        used.append(str(picture))
    if len(used) < 5:
        raise ValueError(
            f"the whole {columns} x {rows} board was found in {len(used)} of {len(pictures)} pictures; at least 5 are needed"
        )
    assert size is not None
    rms, matrix, distortion, _, _ = cv2.calibrateCamera(found_points, image_points, size, None, None)
    return Calibration(
        int(size[0]), int(size[1]), float(matrix[0, 0]), float(matrix[1, 1]), float(matrix[0, 2]), float(matrix[1, 2]),
        tuple(float(k) for k in np.ravel(distortion)[:5]), float(rms), tuple(used),
    )


def render_chessboard(
    width: int, height: int, fx: float, fy: float, cx: float, cy: float, columns: int, rows: int, square: float,
    rotation: Sequence[float], translation: Sequence[float],
) -> Any:
    """A picture (uint8 array) of a chessboard of `columns` x `rows` inner corners through a
    distortion-free pinhole: the board's plane at `translation` (its first inner corner,
    camera frame), turned by the Rodrigues vector `rotation`. For tests of `calibrate`,
    and to check a calibration by eye."""
    import cv2
    import numpy as np

    turn, _ = cv2.Rodrigues(np.asarray(rotation, dtype=np.float64))
    origin = np.asarray(translation, dtype=np.float64)
    normal = turn[:, 2]
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1)
    t = (origin @ normal) / (rays @ normal)
    local = (rays * t[..., None] - origin) @ turn  # board coordinates of each pixel's point
    i, j = np.floor(local[..., 0] / square) + 1, np.floor(local[..., 1] / square) + 1
    inside = (t > 0) & (i >= 0) & (i <= columns) & (j >= 0) & (j <= rows)
    picture = np.full((height, width), 180, np.uint8)
    white = ((i + j) % 2 == 0)
    picture[inside] = np.where(white[inside], 235, 25)
    return cv2.GaussianBlur(picture, (3, 3), 0.8)
