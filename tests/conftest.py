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


CHROMIUM = Path("/usr/bin/chromium")

# Debian's Chromium, headless, with nothing that reaches out to the network by itself.
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def browser_missing() -> str | None:
    """Why the browser tests cannot run here, or None."""
    if not CHROMIUM.exists():
        return f"{CHROMIUM} is missing (`make chromium` installs Debian's chromium)"
    try:
        importlib.import_module("playwright.sync_api")
    except ImportError as error:
        return f"the playwright package is missing (`make build` installs it): {error}"
    return None


class Viewer:
    """A `beaconforage view` process on 127.0.0.1 with a free port; `url` is its page."""

    def __init__(self, *args: str | Path) -> None:
        script = Path(sys.executable).with_name("beaconforage")
        command = [str(script)] if script.exists() else [sys.executable, "-c", "from beaconforage.cli import main; main()"]
        self.process = subprocess.Popen(
            [*command, "view", *map(str, args), "--host", "127.0.0.1", "--port", "0", "--no-browser"],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert self.process.stdout is not None
        line = self.process.stdout.readline()  # the server prints its URL once it listens
        if "http://" not in line:
            self.process.kill()
            _, errors = self.process.communicate(timeout=10)
            raise AssertionError(f"the viewer did not start: {line!r} {errors}")
        self.url = line.split(" at ", 1)[1].split()[0]

    def stop(self) -> None:
        self.process.terminate()
        try:
            self.process.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.communicate()


def assert_one_error_line(process: subprocess.CompletedProcess[str], expected: str | None = None) -> None:
    """A user's mistake: exit status 2, nothing on stdout, one `error: ...` line on stderr
    (exactly `expected` when given)."""
    assert process.returncode == 2, process.stderr
    assert process.stdout == ""
    lines = process.stderr.splitlines()
    assert len(lines) == 1, process.stderr
    assert lines[0].startswith("error: ")
    if expected is not None:
        assert lines[0] == expected
