"""The package as a user installs it: the wheel in a fresh virtual environment, run from a
directory outside the checkout, with the scenarios and experiments it ships."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from conftest import REPO

LOCK = REPO / "requirements.lock"


def _name(requirement: str) -> str:
    return re.split(r"[\[<>=!~; ]", requirement, maxsplit=1)[0].lower().replace("_", "-")


def test_the_lock_pins_every_dependency_of_pyproject() -> None:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    wanted = {_name(r) for r in project["dependencies"] + project["optional-dependencies"]["dev"]} | {"maturin"}
    pinned = {}
    for line in LOCK.read_text().splitlines():
        if line and not line.startswith("#"):
            name, equals, version = line.partition("==")
            assert equals and version, f"requirements.lock: {line!r} is not pinned"
            pinned[_name(name)] = version
    assert wanted <= set(pinned), f"not in requirements.lock (run make lock): {sorted(wanted - set(pinned))}"


@pytest.mark.core
def test_the_wheel_installs_and_runs_outside_the_checkout(tmp_path: Path) -> None:
    maturin = Path(sys.executable).parent / "maturin"
    built = subprocess.run(
        [str(maturin), "build", "--release", "--quiet", "-o", str(tmp_path / "dist")],
        cwd=REPO, capture_output=True, text=True, timeout=900, check=False,
    )
    assert built.returncode == 0, built.stderr
    (wheel,) = (tmp_path / "dist").glob("beaconforage-*.whl")
    venv = tmp_path / "fresh"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    # --no-compile: byte-compiling every dependency took half of this test, and a user's
    # first import compiles what it needs all the same.
    installed = subprocess.run(
        [str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "--no-compile", "-c", str(LOCK), str(wheel)],
        capture_output=True, text=True, timeout=900, check=False,
    )
    assert installed.returncode == 0, installed.stderr
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()

    def beaconforage(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [str(venv / "bin" / "beaconforage"), *args], cwd=elsewhere, capture_output=True, text=True, timeout=900, check=False
        )

    where = subprocess.run(
        [str(venv / "bin" / "python"), "-c", "import beaconforage; print(beaconforage.__file__)"],
        cwd=elsewhere, capture_output=True, text=True, timeout=120, check=True,
    )
    assert Path(where.stdout.strip()).is_relative_to(venv), f"not the installed package: {where.stdout}"
    ran = beaconforage("run", "defaults", "--steps", "800", "--seed", "3")
    assert ran.returncode == 0, ran.stderr
    assert ran.stdout.startswith("pellets delivered "), ran.stdout
    reproduced = beaconforage("reproduce", "--runs", "1", "--out", "results")
    assert reproduced.returncode == 0, reproduced.stderr
    assert (elsewhere / "results" / "report" / "report.md").is_file()
    assert "reproduced 5 experiments" in reproduced.stdout
