"""The report of a results directory: loading, figures, report.md and report.html."""

from __future__ import annotations

import base64
import html
import re
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pandas as pd
import pytest
from beaconforage.figures import figure_bytes, plot_experiment, time_ticks
from beaconforage.report import build_report
from beaconforage.results import ResultsError, load_results
from synthetic_results import write_results

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
OCCLUSION_MEANS = {0.0: 30, 0.3: 20, 1.0: 5}


def occlusion_window(values: dict[str, float], replicate: int, step: int) -> int:
    full = OCCLUSION_MEANS[values["p_occlude"]] + replicate - 1
    return full if step > 800 else full // 2


def removal_window(values: dict[str, float], replicate: int, step: int) -> int:
    # 0% occlusion: 10 < 20 < 30, all apart; 90%: 0% and 25% alike (10, 11), 50% far above.
    means = {0.0: {0.0: 10, 0.25: 20, 0.5: 30}, 0.9: {0.0: 10, 0.25: 11, 0.5: 30}}
    return means[values["p_occlude"]][values["p_remove_optimize"]] + replicate - 1


@pytest.fixture
def occlusion_dir(tmp_path: Path) -> Path:
    factors = [("p_occlude", "P_occlude", [0.0, 0.3, 1.0])]
    return write_results(tmp_path / "occlusion", "occlusion", factors, occlusion_window)


@pytest.fixture
def removal_dir(tmp_path: Path) -> Path:
    factors = [("p_occlude", "P_occlude", [0.0, 0.9]), ("p_remove_optimize", "P_remove=P_optimize", [0.0, 0.25, 0.5])]
    return write_results(tmp_path / "removal", "removal", factors, removal_window)


def test_load_results_reads_every_run(occlusion_dir: Path):
    manifest, frame = load_results(occlusion_dir)
    expected = (3 * 3 * 4, "occlusion", [0, 1, 2], [800, 1600, 2400, 3200])
    assert (len(frame), manifest["name"], frame["treatment"].tolist()[::12], frame["step"].tolist()[:4]) == expected
    assert frame.groupby("label")["replicate"].nunique().to_dict() == {
        "P_occlude=0": 3, "P_occlude=0.3": 3, "P_occlude=1": 3
    }


def test_load_results_skips_files_being_written(occlusion_dir: Path):
    (occlusion_dir / "runs" / ".t000-r0003.parquet").write_bytes(b"half a file")
    _, frame = load_results(occlusion_dir)
    assert len(frame) == 36


def test_a_directory_without_experiment_json_is_refused_in_one_line(tmp_path: Path):
    (tmp_path / "runs").mkdir()
    with pytest.raises(ResultsError) as caught:
        build_report(tmp_path)
    expected = f"{tmp_path}: no experiment.json here, so not a sweep's results directory"
    assert str(caught.value) == expected


def test_a_sweep_with_no_finished_run_is_refused(tmp_path: Path):
    directory = write_results(tmp_path / "empty", "occlusion", [("p_occlude", "P_occlude", [0.0, 1.0])],
                              occlusion_window, runs=0)
    with pytest.raises(ResultsError, match="no finished runs"):
        build_report(directory)


def test_several_directories_need_an_output_directory(occlusion_dir: Path, removal_dir: Path):
    with pytest.raises(ResultsError, match="needs an output directory"):
        build_report([occlusion_dir, removal_dir])


def test_report_goes_into_the_results_report_directory_with_its_figures(occlusion_dir: Path):
    out = build_report(occlusion_dir)
    names = sorted(path.name for path in out.iterdir())
    assert (out, names) == (occlusion_dir / "report", ["occlusion.png", "occlusion.svg", "report.html", "report.md"])
    png = (out / "occlusion.png").read_bytes()
    assert png.startswith(PNG_SIGNATURE) and len(png) > 1024, f"not a PNG of some size: {len(png)} bytes"
    svg = ElementTree.fromstring((out / "occlusion.svg").read_bytes())
    assert svg.tag == "{http://www.w3.org/2000/svg}svg"


def test_report_html_needs_no_other_file(occlusion_dir: Path):
    out = build_report(occlusion_dir)
    page = (out / "report.html").read_text(encoding="utf-8")
    sources = re.findall(r'src="([^"]*)"', page)
    assert sources and all(source.startswith("data:image/svg+xml;base64,") for source in sources)
    inline = base64.b64decode(sources[0].split(",", 1)[1])
    assert inline == (out / "occlusion.svg").read_bytes()


def test_report_md_has_each_part_of_a_section(occlusion_dir: Path):
    text = (build_report(occlusion_dir) / "report.md").read_text(encoding="utf-8")
    for part in ("## occlusion (Figure 0)", "### What was run",
                 "![occlusion: pellets_window against time](occlusion.png)",
                 "One-way ANOVA of `pellets_window` at step 3,200 (60 min), 3 treatments, 9 runs: F(2, 6) =",
                 "### Tukey groups", "### Paper vs ours", "| paper | ours | agree | test |"):
        assert part in text, f"missing from report.md: {part}"
    expected_row = "| 1 | P_occlude=1 | 3 | 5 | 1 | 2.52 to 7.48 | a |"
    assert expected_row in text


def test_paper_finding_that_needs_a_missing_treatment_is_undecided(occlusion_dir: Path):
    text = (build_report(occlusion_dir) / "report.md").read_text(encoding="utf-8")
    row = next(line for line in text.splitlines() if line.startswith("| 0%, 10% and 30% occlusion"))
    assert "| undecided |" in row and "no treatment with p_occlude=0.1 in the results" in row


def test_the_same_results_give_the_same_report_bytes(occlusion_dir: Path, tmp_path: Path):
    first, second = build_report(occlusion_dir, tmp_path / "a"), build_report(occlusion_dir, tmp_path / "b")
    for name in ("occlusion.svg", "report.md", "report.html"):
        assert (first / name).read_bytes() == (second / name).read_bytes(), f"{name} differs between two builds"


def test_removal_report_has_table_1_with_overbars(removal_dir: Path):
    out = build_report(removal_dir)
    text = (out / "report.md").read_text(encoding="utf-8")
    expected_rows = [
        "| 0% | 0% (10) a | 25% (20) b | 50% (30) c | 0% < 25% < 50% (ours: same order) |",
        "| 90% | 0% (10) a | 25% (11) a | 50% (30) b | 0% < 25% < 50% (ours: same order) |",
    ]
    for row in expected_rows:
        assert row in text, f"Table 1 row missing: {row}"
    page = (out / "report.html").read_text(encoding="utf-8")
    bar = '<tr class="bar"><td colspan="1"></td><td class="on" colspan="2"></td><td colspan="2"></td></tr>'
    assert page.count('<tr class="bar">') == 1 and bar in page, "one overbar: 0% and 25% at 90% occlusion"


def test_overlapping_groups_get_their_overbars_on_two_lines(tmp_path: Path):
    # At 90% occlusion means 10, 12, 14 with sd 1 in 3 runs: neighbours alike, the ends apart.
    means = {0.0: {0.0: 10, 0.25: 20, 0.5: 30}, 0.9: {0.0: 10, 0.25: 12, 0.5: 14}}
    factors = [("p_occlude", "P_occlude", [0.0, 0.9]), ("p_remove_optimize", "P_remove=P_optimize", [0.0, 0.25, 0.5])]
    directory = write_results(tmp_path / "removal", "removal", factors,
                              lambda v, r, s: means[v["p_occlude"]][v["p_remove_optimize"]] + r - 1)
    out = build_report(directory)
    text = (out / "report.md").read_text(encoding="utf-8")
    assert "| 90% | 0% (10) a | 25% (12) ab | 50% (14) b |" in text
    page = (out / "report.html").read_text(encoding="utf-8")
    bars = re.findall(r'<tr class="bar">.*</tr>', page)
    expected = [
        '<tr class="bar"><td colspan="1"></td><td class="on" colspan="2"></td><td colspan="2"></td></tr>',
        '<tr class="bar"><td colspan="2"></td><td class="on" colspan="2"></td><td colspan="1"></td></tr>',
    ]
    assert bars == expected, "0% with 25%, then 25% with 50%, above the 90% row"


def test_report_html_is_report_md_converted(occlusion_dir: Path):
    out = build_report(occlusion_dir)
    text = (out / "report.md").read_text(encoding="utf-8")
    page = (out / "report.html").read_text(encoding="utf-8")
    headings = [(len(marks), title) for marks, title in re.findall(r"^(#+) (.*)$", text, re.MULTILINE)]
    html_headings = [(int(level), html.unescape(title)) for level, title in re.findall(r"<h(\d)>(.*?)</h\1>", page)]
    assert html_headings == headings
    assert page.count("<table>") == text.count("\n| --- |")
    assert "One-way ANOVA of <code>pellets_window</code>" in page and "p &lt; 0.001" in page


def test_every_p_value_is_written_one_way(occlusion_dir: Path, removal_dir: Path, tmp_path: Path):
    text = (build_report([occlusion_dir, removal_dir], tmp_path / "all") / "report.md").read_text(encoding="utf-8")
    written = re.findall(r"\bp(?:_adj)? ([=<] [0-9.e+-]+)", text)
    odd = [p for p in written if not re.fullmatch(r"= [01]\.\d{3}|< 0\.001|< 0\.05", p)]
    assert len(written) > 10 and not odd, f"p-values written another way: {odd}"
    tukey = _table_after(text, "#### Every pair (Tukey HSD)")
    cells = [row.split(" | ")[3] for row in tukey[2:]]
    assert cells and all(re.fullmatch(r"[01]\.\d{3}|< 0\.001", cell) for cell in cells), cells


def test_combined_report_has_one_section_per_experiment(occlusion_dir: Path, removal_dir: Path, tmp_path: Path):
    out = build_report([occlusion_dir, removal_dir], tmp_path / "all")
    text = (out / "report.md").read_text(encoding="utf-8")
    headings = [line for line in text.splitlines() if line.startswith("## ")]
    assert headings == ["## Summary", "## occlusion (Figure 0)", "## removal (Figure 0)"]
    assert sorted(p.name for p in out.glob("*.png")) == ["occlusion.png", "removal.png"]


def test_figure_5_layout_leaves_out_an_occlusion_level_and_styles_by_removal(removal_dir: Path):
    manifest, frame = load_results(removal_dir)
    figure = plot_experiment(frame, manifest, omit={"p_occlude": [0.9]})
    lines = [line for line in figure.axes[0].get_lines() if line.get_xdata().size > 1]
    styles = sorted({line.get_linestyle() for line in lines})
    assert (len(lines), styles) == (3, ["-", "--", ":"])
    svg = figure_bytes(figure, "svg")
    assert svg == figure_bytes(plot_experiment(frame, manifest, omit={"p_occlude": [0.9]}), "svg")


def test_time_ticks_label_hours_for_twelve_hours():
    positions, labels = time_ticks(38400)
    assert positions == [0, 6400, 12800, 19200, 25600, 32000, 38400]
    assert labels[2] == "12,800\n(4 hours)"


# --- what the robots did, and the readings ----------------------------------------------


def occlusion_activity(values: dict[str, float], replicate: int, step: int) -> dict[str, int]:
    """Per window: 10 deploy tries, 2 of them placed, the rest failing the spot check and at
    walls; 100 robot-steps, a quarter of them surveying; one pellet picked up after 600 steps."""
    occluded = values["p_occlude"] > 0
    return {
        "deploy_tries": 10, "deploys": 2, "deploy_failed_spot_check": 3, "deploy_failed_wall": 5,
        "can_move_ok": 1, "can_move_unmet_1": 3, "goto_arrived": 9, "goto_target_gone": 1,
        "time_surveying": 25, "time_travelling": 75, "time_bumping": 10 if occluded else 0,
        "pellets_picked_up": 1, "trip_steps_to_food": 600,
    }


@pytest.fixture
def counted_occlusion_dir(tmp_path: Path) -> Path:
    factors = [("p_occlude", "P_occlude", [0.0, 0.3, 1.0])]
    return write_results(tmp_path / "occlusion", "occlusion", factors, occlusion_window, activity=occlusion_activity)


def _table_after(text: str, heading: str) -> list[str]:
    lines = text.split(heading, 1)[1].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| treatment"))
    return [line for line in lines[start:] if line.startswith("|")][:5]


def test_report_shows_what_the_robots_did_per_treatment(counted_occlusion_dir: Path):
    out = build_report(counted_occlusion_dir)
    text = (out / "report.md").read_text(encoding="utf-8")
    deploys = _table_after(text, "#### Deploys and the beacon supply")
    # Four windows per run: 40 tries, 8 placed, 12 failing the spot check, 20 at walls.
    assert deploys[2].startswith("| P_occlude=0 | 40 | 8 | 12 | 20 | 0 | 0 | 0 |"), deploys[2]
    moves = _table_after(text, "#### CanMoveBeacon and MoveBeacon")
    assert moves[2].startswith("| P_occlude=0 | 16 | 25% | 0% | 75% |"), moves[2]
    time = _table_after(text, "#### Where the robots' time went")
    shares = "| P_occlude=0.3 | 25% | 75% | 0% | 0% | 0% | 0% | 10% |"
    assert time[3].startswith(shares), time[3]
    assert time[3].endswith("| 4 | 600 | 0 |"), "4 pellets picked up, 600 steps each; deliveries took no steps"
    means = pd.read_csv(out / "occlusion-activity.csv", index_col="label")
    assert (means.loc["P_occlude=1", "deploy_tries"], means.loc["P_occlude=1", "time_bumping"]) == (40, 40)


def test_results_without_counters_say_so(occlusion_dir: Path):
    text = (build_report(occlusion_dir) / "report.md").read_text(encoding="utf-8")
    assert "These results have no counters of the algorithm" in text
    assert not (occlusion_dir / "report" / "occlusion-activity.csv").exists()


READING = {"name": "d12-first", "decision": "D12", "label": "D12 first", "description": "Very close is far.",
           "experiments": ["occlusion"], "set": {"controller.deploy_min_spacing": 0.5}}


def test_sensitivity_table_sets_each_finding_beside_each_reading(tmp_path: Path):
    factors = [("p_occlude", "P_occlude", [0.0, 0.1, 0.3, 0.7, 0.9, 1.0])]
    # Defaults: 0-30% alike, the rest apart and falling. The reading: every level apart.
    alike = {0.0: 30, 0.1: 30, 0.3: 30, 0.7: 20, 0.9: 10, 1.0: 5}
    apart = {0.0: 60, 0.1: 50, 0.3: 40, 0.7: 30, 0.9: 20, 1.0: 10}
    defaults = write_results(tmp_path / "defaults", "occlusion", factors,
                             lambda v, r, s: alike[v["p_occlude"]] + r % 2, runs=5)
    reading = write_results(tmp_path / "reading", "occlusion", factors,
                            lambda v, r, s: apart[v["p_occlude"]] + r % 2, runs=5, extra={"reading": READING})
    out = build_report([defaults], tmp_path / "report", readings=[reading])
    text = (out / "report.md").read_text(encoding="utf-8")
    assert "## Sensitivity: each finding under each reading" in text
    assert "| d12-first | D12 | Very close is far. | occlusion |" in text
    assert "| defaults | 3 of 3 |" in text and "| d12-first | 2 of 3 |" in text
    sensitivity = text.split("## Sensitivity", 1)[1]
    row = next(line for line in sensitivity.splitlines() if line.startswith("| 0%, 10% and 30% occlusion"))
    defaults_cell, reading_cell = row.split(" | ")[1:3]
    assert defaults_cell.startswith("yes: P_occlude=0 vs P_occlude=0.1"), defaults_cell
    assert reading_cell.startswith("no: P_occlude=0 vs P_occlude=0.1: p_adj < 0.001, significant"), reading_cell


def test_a_reading_report_names_its_reading(tmp_path: Path):
    factors = [("p_occlude", "P_occlude", [0.0, 1.0])]
    reading = write_results(tmp_path / "reading", "occlusion", factors, occlusion_window, extra={"reading": READING})
    text = (build_report(reading) / "report.md").read_text(encoding="utf-8")
    assert "## occlusion (Figure 0), reading d12-first" in text
    assert "| reading | D12 first: Very close is far. |" in text


def test_readings_must_be_results_of_a_reading(occlusion_dir: Path, removal_dir: Path, tmp_path: Path):
    with pytest.raises(ResultsError, match="not the results of a reading"):
        build_report([occlusion_dir], tmp_path / "report", readings=[removal_dir])


@pytest.mark.core
def test_the_state_columns_are_the_measurement_columns_that_count_no_window() -> None:
    import beaconforage._core as core
    from beaconforage.activity import STATE_COLUMNS

    windows = core.MEASUREMENT_WINDOW_COLUMNS
    assert [c for c in core.MEASUREMENT_COLUMNS if c not in windows] == list(STATE_COLUMNS)
    assert set(windows) <= set(core.MEASUREMENT_COLUMNS)


# --- run files must belong to their sweep (issue 11, D7) -------------------------------------


@pytest.mark.parametrize(
    ("copy_as", "reason"),
    [
        ("t000-r0005.parquet", "holds treatment 0, replicate 0, not what its name says"),
        ("t001-r0000.parquet", "holds treatment 0, replicate 0, not what its name says"),
        ("t099-r0000.parquet", "holds treatment 0, replicate 0, not what its name says"),
        ("copy.parquet", "not a run file's name (tTTT-rRRRR.parquet)"),
    ],
)
def test_a_copied_or_renamed_run_file_is_refused_not_counted(occlusion_dir: Path, copy_as: str, reason: str):
    runs = occlusion_dir / "runs"
    (runs / copy_as).write_bytes((runs / "t000-r0000.parquet").read_bytes())
    with pytest.raises(ResultsError) as raised:
        build_report(occlusion_dir)
    assert str(raised.value) == f"{runs / copy_as}: {reason}"


def test_a_run_file_edited_to_pass_as_another_replicate_is_refused(occlusion_dir: Path):
    runs = occlusion_dir / "runs"
    table = pd.read_parquet(runs / "t000-r0000.parquet").assign(replicate=5)
    table.to_parquet(runs / "t000-r0005.parquet")
    with pytest.raises(ResultsError, match="its seed is not replicate 5's of treatment 0"):
        load_results(occlusion_dir)


def test_a_foreign_parquet_file_in_runs_is_refused(occlusion_dir: Path):
    foreign = occlusion_dir / "runs" / "t000-r0009.parquet"
    pd.DataFrame({"step": [800], "pellets_window": [3]}).to_parquet(foreign)
    with pytest.raises(ResultsError, match="not a run of a sweep"):
        load_results(occlusion_dir)


def test_too_few_runs_decide_no_finding_and_every_anova_gives_its_power(occlusion_dir: Path):
    text = (build_report(occlusion_dir) / "report.md").read_text(encoding="utf-8")
    rows = [line for line in text.splitlines() if line.startswith("| Small amounts of occlusion")]
    assert rows and "| undecided |" in rows[0] and "n = 3 runs per treatment, too few to decide (at least 5)" in rows[0]
    assert "With these runs it finds a medium effect (Cohen's f = 0.25) " in text


@pytest.mark.core
def test_an_exchange_sweep_reports_what_the_radio_carried(tmp_path: Path) -> None:
    """D56's cost: the motes' broadcasts beside the robots' calls, per treatment, from a real sweep."""
    from conftest import beaconforage

    scenario = tmp_path / "short.toml"
    scenario.write_text('name = "short"\nsteps = 1600\n')
    results = tmp_path / "results"
    done = beaconforage("sweep", scenario, "--vary", "exchange.period=0,10,40", "--runs", "2", "--workers", "1", "--out", results)
    assert done.returncode == 0, done.stderr
    frame = load_results(results)[1]
    last = frame.sort_values("step").groupby(["treatment", "replicate"]).tail(1)
    broadcasts = last.groupby("treatment")["radio_mote_broadcasts"].mean().tolist()
    assert broadcasts[0] == 0 and broadcasts[1] > broadcasts[2] > 0, broadcasts
    assert (last["radio_robot_exchanges"] > 0).all()
    text = (build_report(results) / "report.md").read_text()
    section = text.split("### What the radio carried")[1].split("\n### ")[0]
    rows = [line.split(" | ") for line in section.splitlines() if line.startswith("| period=")]
    assert [row[0] for row in rows] == ["| period=0", "| period=10", "| period=40"]
    for row, (_, runs) in zip(rows, last.groupby("treatment"), strict=True):
        calls, sent = runs["radio_robot_exchanges"].mean(), runs["radio_mote_broadcasts"].mean()
        assert row[4] == f"{2 * calls + sent:,.0f}", (row, calls, sent)  # two messages a call, one a broadcast
