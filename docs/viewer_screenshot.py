"""Take docs/viewer.png, the README's picture of the viewer.

    .venv/bin/python docs/viewer_screenshot.py [OUT.png]

Starts `beaconforage view scenarios/defaults.toml` on 127.0.0.1, lets it run to about an
hour and a half of robot time (4,800 steps, at 3,000 steps per second), pauses, switches
the foraging heat layer on, points at a robot and takes the page with Debian's Chromium.
"""

from __future__ import annotations

import io
import subprocess
import sys
import tempfile
from pathlib import Path

from PIL import Image
from playwright.sync_api import sync_playwright

REPO = Path(__file__).resolve().parent.parent
ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]


def main(out: Path) -> None:
    script = Path(sys.executable).with_name("beaconforage")
    server = subprocess.Popen(
        [str(script), "view", "scenarios/defaults.toml", "--speed", "3000", "--no-browser"],
        cwd=REPO, stdout=subprocess.PIPE, text=True,
    )
    try:
        assert server.stdout is not None
        url = server.stdout.readline().split(" at ", 1)[1].split()[0]
        with sync_playwright() as playwright, tempfile.TemporaryDirectory() as profile:
            context = playwright.chromium.launch_persistent_context(
                profile, executable_path="/usr/bin/chromium", headless=True, args=ARGS,
                viewport={"width": 1200, "height": 760},
            )
            page = context.new_page()
            page.goto(url)
            page.wait_for_function("viewer.frame !== null && viewer.frame.step >= 4800", timeout=60_000)
            page.click("#play")
            page.wait_for_function("!viewer.state.playing")
            page.check("#layer-foraging")
            point = page.evaluate(
                "(() => { const r = viewer.frame.robots; const i = r.ferrying.indexOf(1);"
                " return viewer.clientPoint(r.x[i], r.y[i]); })()"
            )
            page.mouse.move(*point)
            page.wait_for_timeout(300)
            picture = Image.open(io.BytesIO(page.screenshot()))
            context.close()
    finally:
        server.terminate()
        server.wait(timeout=10)
    picture.convert("RGB").save(out, optimize=True)  # no alpha channel: a quarter fewer bytes


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else REPO / "docs" / "viewer.png")
