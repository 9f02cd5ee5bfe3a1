"""`beaconforage camera calibrate`: a camera's intrinsics from pictures of a chessboard,
checked on pictures rendered through a known pinhole."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from beaconforage.calibrate import render_chessboard
from conftest import assert_one_error_line, beaconforage

CAMERA = {"width": 640, "height": 480, "fx": 600.0, "fy": 605.0, "cx": 322.0, "cy": 238.0}


def pictures(directory: Path, count: int = 14, seed: int = 1) -> list[Path]:
    """Views of a 9 x 6 board of 25 mm squares, tilted and shifted about, 0.35 to 0.6 m away."""
    import cv2

    rng = np.random.default_rng(seed)
    paths = []
    for k in range(count):
        rotation = [rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3)]
        translation = [rng.uniform(-0.12, 0.0), rng.uniform(-0.1, 0.0), rng.uniform(0.35, 0.6)]
        picture = render_chessboard(*CAMERA.values(), 9, 6, 0.025, rotation, translation)
        paths.append(directory / f"view{k:02d}.png")
        cv2.imwrite(str(paths[-1]), picture)
    return paths


def test_calibration_finds_the_pinhole_the_pictures_were_taken_with(tmp_path: Path) -> None:
    out = tmp_path / "camera.toml"
    result = beaconforage("camera", "calibrate", *pictures(tmp_path), "--board", "9x6", "--square", "0.025", "--out", out)
    assert result.returncode == 0, result.stderr
    assert out.read_text() == result.stdout, "the file holds what was printed"
    camera = tomllib.loads(result.stdout)["camera"]
    assert (camera["width"], camera["height"]) == (640, 480)
    for key in ("fx", "fy"):
        assert abs(camera[key] / CAMERA[key] - 1) < 0.01, f"{key} = {camera[key]}, taken with {CAMERA[key]}"
    for key in ("cx", "cy"):
        assert abs(camera[key] - CAMERA[key]) < 3, f"{key} = {camera[key]}, taken with {CAMERA[key]}"
    assert len(camera["distortion"]) == 5 and abs(camera["distortion"][0]) < 0.05, "a distortion-free lens"
    assert "reprojection error 0." in result.stdout


@pytest.mark.parametrize(
    "args, expected",
    [
        (["--board", "9by6"], "error: --board 9by6: inner corners as COLUMNSxROWS, e.g. 9x6"),
        (["--board", "5x4"], "error: the whole 5 x 4 board was found in 0 of 14 pictures; at least 5 are needed"),
    ],
)
def test_calibration_mistakes_print_one_error_line(tmp_path: Path, args: list[str], expected: str) -> None:
    assert_one_error_line(beaconforage("camera", "calibrate", *pictures(tmp_path), *args), expected)


def test_a_picture_that_is_not_one_is_named(tmp_path: Path) -> None:
    bad = tmp_path / "notes.png"
    bad.write_text("not a picture")
    result = beaconforage("camera", "calibrate", *pictures(tmp_path, 5), bad)
    assert_one_error_line(result, f"error: {bad}: not a picture that can be read")
    assert_one_error_line(beaconforage("camera", "calibrate", tmp_path / "nope.png"), f"error: {tmp_path / 'nope.png'}: no such file")
