"""The viewer in a real browser: Playwright drives Debian's Chromium against
`beaconforage view` processes on 127.0.0.1."""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from beaconforage import load_scenario, run
from beaconforage.record import Recorder
from beaconforage.render import heat_grid, network_edges
from beaconforage.run import PHEROMONES
from beaconforage.snapshots import Frame, layout_message
from conftest import CHROMIUM, CHROMIUM_ARGS, SCENARIOS, Viewer

pytestmark = [pytest.mark.core, pytest.mark.browser]

DEFAULTS = SCENARIOS / "defaults.toml"
TIMEOUT_MS = 15_000


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright, tempfile.TemporaryDirectory(prefix="beaconforage-chromium-") as profile:
        context = playwright.chromium.launch_persistent_context(
            profile,
            executable_path=str(CHROMIUM),
            headless=True,
            args=CHROMIUM_ARGS,
            viewport={"width": 1280, "height": 860},
        )
        context.set_default_timeout(TIMEOUT_MS)
        yield context
        context.close()


@pytest.fixture(scope="module")
def viewer() -> Iterator[Viewer]:
    process = Viewer(DEFAULTS, "--speed", "1000")
    yield process
    process.stop()


@pytest.fixture()
def page(browser: Any, viewer: Viewer) -> Iterator[Any]:
    """The viewer's page, opened fresh (its own run); no console errors allowed."""
    opened = browser.new_page()
    problems: list[str] = []
    opened.on("console", lambda message: problems.append(f"console {message.type}: {message.text}") if message.type in ("error", "warning") else None)
    opened.on("pageerror", lambda error: problems.append(f"page error: {error}"))
    opened.goto(viewer.url)
    opened.wait_for_function("viewer.frame !== null && viewer.hello !== null")
    yield opened
    opened.close()
    assert problems == [], "the browser console reported problems"


def robot_positions(page: Any) -> list[list[float]]:
    return page.evaluate("[viewer.frame.robots.x, viewer.frame.robots.y]")


def test_robots_move_between_two_frames(page: Any) -> None:
    page.wait_for_function("viewer.frame.step >= 200")
    first_step = page.evaluate("viewer.frame.step")
    first_positions = robot_positions(page)
    first_picture = page.locator("#field").screenshot()
    page.wait_for_function(f"viewer.frame.step >= {first_step + 300}")
    second_positions = robot_positions(page)
    second_picture = page.locator("#field").screenshot()
    assert second_positions != first_positions, "no robot moved in 300 steps"
    assert second_picture != first_picture, "the canvas did not change as the robots moved"
    assert "pellets delivered" in page.inner_text("#status")
    assert page.inner_text("#run-name").startswith("defaults · 100 robots · seed 1")


def test_the_side_panel_shows_what_the_robots_did_so_far(page: Any) -> None:
    page.wait_for_function("viewer.frame.step >= 400")
    page.click("#play")  # pause, so that the panel and the frame stay the same
    page.wait_for_function("!viewer.state.playing")
    step = page.evaluate("viewer.frame.step")
    page.wait_for_function(f"document.getElementById('status').innerText.includes('step {step} ')")
    page.click("details[aria-label='what the robots did'] summary")  # folded until asked for
    panel = page.inner_text("#activity")
    shown = {line.split("\t")[0]: line.split("\t", 1)[1] for line in panel.splitlines() if "\t" in line}
    assert list(shown) == ["deploys", "deploys failed", "beacons", "MoveBeacon", "RemoveBeacon", "GoTo", "Panic", "time"]
    counts = page.evaluate("Object.fromEntries(viewer.hello.layout.activity.map((n, i) => [n, viewer.frame.activity[i]]))")
    assert counts["goto_arrived"] > 0, "no GoTo arrived in 400 steps"
    assert shown["GoTo"].startswith(f"{counts['goto_arrived']} arrived"), shown["GoTo"]
    assert shown["deploys"] == f"{counts['deploys']} placed of {counts['deploy_tries']} tried"


def test_a_step_while_paused_advances_one_step(page: Any) -> None:
    page.wait_for_function("viewer.frame.step > 0")
    page.click("#play")  # pause
    page.wait_for_function("!viewer.state.playing")
    page.wait_for_timeout(200)  # frames already on their way arrive
    before = page.evaluate("viewer.frame.step")
    assert page.inner_text("#play") == "Play"
    page.click("#step")
    page.wait_for_function(f"viewer.frame.step === {before + 1}")
    page.wait_for_timeout(300)
    assert page.evaluate("viewer.frame.step") == before + 1, "paused, the run went on by itself"
    assert f"step {before + 1} of 38400" in page.inner_text("#status")


def test_a_changed_probability_restarts_the_run_with_it(page: Any) -> None:
    # p_acquire = 0: no robot ever picks up a beacon, so none is ever deployed.
    page.fill("#p-p_acquire", "0")
    page.click("#apply")
    page.wait_for_function("viewer.hello.probabilities.p_acquire === 0")
    assert page.locator("#error").is_hidden()
    assert "restarts the run" in page.get_attribute("#apply", "title")
    page.wait_for_function("viewer.frame.step >= 1200")
    carried, deployed = page.evaluate(
        """() => {
        const { robots, beacons } = viewer.frame;
        const deployed = beacons.kind.filter((kind, i) => kind === 2 && beacons.place[i] === 0 && beacons.deployed[i]);
        return [robots.beacons_carried.reduce((a, b) => a + b, 0), deployed.length];
    }"""
    )
    assert (carried, deployed) == (0, 0)
    assert "beacons: 0 deployed" in page.inner_text("#status")

    page.fill("#p-p_follow", "1.5")
    page.click("#apply")
    page.wait_for_selector("#error:not([hidden])")
    assert page.inner_text("#error") == "page: p_follow = 1.5: probabilities.p_follow = 1.5: must be at most 1"
    assert page.evaluate("viewer.hello.probabilities.p_follow") == 0.9, "an invalid value changed the run"


def test_new_seed_and_hovering_a_robot_shows_its_state(page: Any) -> None:
    page.click("#new-seed")
    page.wait_for_function("viewer.hello.seed === 2")
    # A new run's hello clears the frame until its first frame comes.
    page.wait_for_function("viewer.frame !== null && viewer.frame.robots.released.filter(Boolean).length >= 3")
    page.click("#play")  # pause, so the robot stays under the mouse
    page.wait_for_function("!viewer.state.playing")
    x, y = page.evaluate(
        "(() => { const r = viewer.frame.robots; const i = r.released.indexOf(1); return viewer.clientPoint(r.x[i], r.y[i]); })()"
    )
    page.mouse.move(x, y)
    page.wait_for_selector("#tooltip:not([hidden])")
    text = page.inner_text("#tooltip")
    assert text.startswith("Robot "), text
    # The paper's c, p and n, each said in words.
    assert "beacon at hand (c): " in text and "came from (p): " in text and "going to (n): " in text, text
    assert "program: " in text
    nest = page.evaluate("viewer.clientPoint(...viewer.hello.layout.nests[0].slice(0, 2))")
    page.mouse.click(*nest)
    assert page.inner_text("#inspector").startswith(("Beacon nest 0", "Robot ")), page.inner_text("#inspector")


def test_at_1200_by_760_the_legend_and_the_probabilities_are_in_view(page: Any) -> None:
    page.set_viewport_size({"width": 1200, "height": 760})
    page.wait_for_timeout(100)
    bottoms = page.evaluate("['#legend', '#probabilities', '#apply'].map((s) => document.querySelector(s).getBoundingClientRect().bottom)")
    assert all(0 < bottom <= 760 for bottom in bottoms), f"below the fold: {bottoms}"


def test_save_frame_downloads_the_field_as_a_png(page: Any) -> None:
    page.click("#play")
    page.wait_for_function("!viewer.state.playing")
    with page.expect_download() as download:
        page.click("#save-frame")
    saved = download.value
    step = page.evaluate("viewer.frame.step")
    assert saved.suggested_filename == f"defaults-seed1-step{step}.png"
    assert Path(saved.path()).read_bytes().startswith(b"\x89PNG")


def test_the_chart_counts_pellets_per_15_minutes(page: Any) -> None:
    # Windows end at multiples of 800 steps; each counts from the last sample at or before its end.
    series = [[0, 0], [400, 2], [800, 5], [1200, 6], [1700, 9], [2000, 9]]
    assert page.evaluate(f"viewer.pelletsPerWindow({series}, 800)") == [[800, 5], [1600, 1]]


def test_heat_layers_switch_on_and_off(page: Any) -> None:
    page.wait_for_function("viewer.frame.step >= 1500")
    page.click("#play")
    page.wait_for_function("!viewer.state.playing")
    page.wait_for_timeout(200)
    plain = page.locator("#field").screenshot()
    page.check("#layer-wandering")
    page.wait_for_timeout(200)
    heated = page.locator("#field").screenshot()
    page.uncheck("#layer-wandering")
    page.wait_for_timeout(200)
    assert heated != plain
    assert page.locator("#field").screenshot() == plain


def test_replay_plays_a_recording_with_a_time_slider(browser: Any, tmp_path: Path) -> None:
    scenario = load_scenario(DEFAULTS, {"steps": "2000"})
    recorder = Recorder(scenario, 5, every=50)
    run(scenario, 5, recorder=recorder)
    recorder.save(tmp_path / "run.bfrec")
    replay = Viewer("--replay", tmp_path / "run.bfrec", "--speed", "10")
    page = browser.new_page()
    problems: list[str] = []
    page.on("pageerror", lambda error: problems.append(str(error)))
    page.on("console", lambda message: problems.append(message.text) if message.type == "error" else None)
    try:
        page.goto(replay.url)
        page.wait_for_function("viewer.frame !== null")
        assert page.locator("#timeline").is_visible()
        assert page.locator("#new-seed").is_hidden()
        assert page.locator("#apply").is_disabled()
        # One JS turn: a frame arriving between setting the slider and the input event
        # would move the slider back (every frame sets it).
        page.evaluate(
            "(() => { const t = document.getElementById('timeline'); t.value = 1234;"
            " t.dispatchEvent(new Event('input')); })()"
        )
        page.wait_for_function("viewer.frame.step === 1200")
        page.click("#step")
        page.wait_for_function("viewer.frame.step === 1250")
        assert "step 1250 of 2000" in page.inner_text("#status")
    finally:
        page.close()
        replay.stop()
    assert problems == []


BEYOND = """name = "beyond"
[field]
width = 60.0
height = 60.0
[[field.walls]]
points = [[20.0, 40.0], [40.0, 20.0]]
[[field.walls]]
points = [[45.0, 45.0], [52.0, 45.0], [52.0, 52.0]]
closed = true
[[nest]]
x = 8.0
y = 8.0
[[nest]]
x = 52.0
y = 8.0
[food]
x = 8.0
y = 52.0
[robots]
count = 10
[[events]]
kind = "food_move"
step = 300
x = 30.0
y = 52.0
"""


def test_walls_several_nests_and_a_food_that_moves_are_drawn_where_they_are(browser: Any, tmp_path: Path) -> None:
    """A world beyond the paper's: the walls are painted, the second nest is a nest to the
    pointer, and the food is drawn where it went once it moved."""
    scenario = tmp_path / "beyond.toml"
    scenario.write_text(BEYOND)
    process = Viewer(scenario, "--speed", "200")
    opened = browser.new_page()
    problems: list[str] = []
    opened.on("pageerror", lambda error: problems.append(f"page error: {error}"))
    opened.on("console", lambda message: problems.append(message.text) if message.type in ("error", "warning") else None)
    try:
        opened.goto(process.url)
        opened.wait_for_function("viewer.frame !== null && viewer.hello !== null")
        layout = opened.evaluate("viewer.hello.layout")
        assert [disk[:2] for disk in layout["nests"]] == [[8.0, 8.0], [52.0, 8.0]] and len(layout["foods"]) == 1
        assert layout["walls"][0] == [20.0, 40.0, 40.0, 20.0] and len(layout["solid_walls"]) == 1
        # The wall's middle, and the inside of the solid one, are painted in the walls' colour.
        colours = opened.evaluate(
            """(() => {
              const canvas = document.getElementById('field'), box = canvas.getBoundingClientRect(), s = devicePixelRatio;
              const picture = canvas.getContext('2d').getImageData(0, 0, canvas.width, canvas.height);  // one readback
              return [[30, 30], [50, 47]].map(([x, y]) => {
                const [px, py] = viewer.clientPoint(x, y);
                const at = 4 * (Math.round((py - box.top) * s) * canvas.width + Math.round((px - box.left) * s));
                return Array.from(picture.data.slice(at, at + 3));
              });
            })()"""
        )
        assert colours == [[0x3D, 0x3D, 0x3D]] * 2, colours
        opened.click("#play")  # pause where the robots are not on the second nest
        opened.wait_for_function("!viewer.state.playing")
        second = opened.evaluate("viewer.clientPoint(52.0, 8.0)")
        opened.mouse.click(*second)
        # The inspector is filled in by the page's click handler: wait for it, not a moment.
        kept = "['Beacon nest 1', 'Robot '].some((s) => document.getElementById('inspector').innerText.startsWith(s))"
        from playwright.sync_api import TimeoutError as PlaywrightTimeout

        try:
            opened.wait_for_function(kept, timeout=5000)
        except PlaywrightTimeout:
            pytest.fail(f"the inspector shows {opened.inner_text('#inspector')!r}")
        opened.click("#play")
        opened.wait_for_function("viewer.frame.step > 300")
        food = opened.evaluate("[viewer.frame.beacons.x[2], viewer.frame.beacons.y[2]]")
        assert food == [30.0, 52.0]
    finally:
        opened.close()
        process.stop()
    assert problems == [], problems


# --- the page's drawing computes what render.py's does --------------------------------------

# Real runs: defaults' square field with beacons carried and in the dispenser (out of the
# field) and no foraging pheromone yet; validation's 65 x 100 field, every pheromone laid.
TWIN_RUNS = {"defaults": (DEFAULTS, 1600), "validation": (SCENARIOS / "validation.toml", 400)}

# viewer.js keeps heat in a Float32Array, and its Gaussians too: three float32 roundings
# (2**-24 each, about 6e-8) against numpy's float64, so 1e-6 is some five times their sum.
FLOAT32_RTOL = 1e-6
# viewer.js skips a beacon's rows where the Gaussian's factor along y is below 1e-3, and a
# beacon's heat there is at most that: an alpha of at most 255 * 1e-3 * heat_alpha = 0.14,
# which rounds to 0, so nothing it would paint is lost.
HEAT_SKIPPED = 1e-3


@pytest.fixture(scope="module", params=list(TWIN_RUNS))
def snapshot(request: pytest.FixtureRequest) -> tuple[dict[str, Any], Frame]:
    """The layout and a frame of a short run, as render.py draws them."""
    import beaconforage._core as core

    path, steps = TWIN_RUNS[request.param]
    simulation = core.Simulation(load_scenario(path).to_core(), 1)
    simulation.advance(steps)
    return layout_message(simulation.layout()), Frame.from_snapshot(simulation.snapshot())


def exact_beacons(frame: Frame) -> dict[str, list[Any]]:
    """The frame's beacons as a frame message has them (booleans as 0 and 1), but with the
    frame's own floats (float32, exactly as doubles) rather than rounded for the wire: the
    twins read the very same numbers."""
    return {
        name: (values.astype(np.float64) if values.dtype.kind == "f" else values.astype(np.int64)).tolist()
        for name, values in frame.beacons.items()
    }


def test_the_browser_draws_the_network_edges_render_draws(page: Any, snapshot: tuple[dict[str, Any], Frame]) -> None:
    layout, frame = snapshot
    expected = network_edges(layout, frame)
    drawn = page.evaluate("([layout, beacons]) => viewer.networkEdges(layout, beacons)", [layout, exact_beacons(frame)])
    result = {(a, b) for a, b in drawn}
    assert len(result) == len(drawn), "the page draws an edge twice"
    assert len(expected) >= 45, "too small a network to compare"  # validation's 45, defaults' 136
    assert result == set(expected)


def test_the_browser_spreads_the_heat_render_spreads(page: Any, snapshot: tuple[dict[str, Any], Frame]) -> None:
    layout, frame = snapshot
    drawn = page.evaluate(
        """([layout, beacons, pheromones]) => {
            const { columns, rows, grids } = viewer.heatGrids(layout, viewer.hello.style, beacons, pheromones);
            return { columns, rows, grids: grids.map((grid) => Array.from(grid)) };
        }""",
        [layout, exact_beacons(frame), list(PHEROMONES)],
    )
    laid = 0
    for name, values in zip(PHEROMONES, drawn["grids"], strict=True):
        expected = heat_grid(layout, frame, name)
        assert (drawn["rows"], drawn["columns"]) == expected.shape
        result = np.array(values).reshape(expected.shape)[::-1]  # the page's row 0 is the field's top
        seen = expected >= HEAT_SKIPPED
        np.testing.assert_allclose(result[seen], expected[seen], rtol=FLOAT32_RTOL, atol=0, err_msg=name)
        # Below that, the page leaves out some beacons' faint tails: never more heat than render's.
        faint = result[~seen]
        assert np.all((faint >= 0) & (faint <= expected[~seen] * (1 + FLOAT32_RTOL))), name
        laid += bool(seen.any())
    assert laid >= 2, "too few pheromones laid to compare"
