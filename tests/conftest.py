"""Shared test helpers: the Rust extension's availability and the CLI as a subprocess."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SCENARIOS = REPO / "scenarios"


def _core_import_error() -> str | None:
    try:
        importlib.import_module("beaconforage._core")
    except ImportError as error:
        return str(error)
    return None


CORE_IMPORT_ERROR = _core_import_error()


def pytest_runtest_setup(item: pytest.Item) -> None:
    """Tests marked `core` skip without the extension, except under `make test` or CI."""
    if item.get_closest_marker("core") is None or CORE_IMPORT_ERROR is None:
        return
    if os.environ.get("BEACONFORAGE_REQUIRE_CORE") or os.environ.get("CI"):
        pytest.fail(f"beaconforage._core must be built for this test: {CORE_IMPORT_ERROR}")
    pytest.skip(
        f"the Rust extension beaconforage._core is not built (`make build`): {CORE_IMPORT_ERROR}"
    )


def beaconforage(*args: str | Path, cwd: Path = REPO) -> subprocess.CompletedProcess[str]:
    """Run the `beaconforage` command as a user would, capturing its output."""
    script = Path(sys.executable).with_name("beaconforage")
    if script.exists():
        command = [str(script)]
    else:  # a source checkout on PYTHONPATH, without the installed script
        code = "import sys; from beaconforage.cli import main; sys.exit(main())"
        command = [sys.executable, "-c", code]
    return subprocess.run(
        [*command, *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=600,
        check=False,
    )
