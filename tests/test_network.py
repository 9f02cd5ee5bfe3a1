"""`beaconforage run --beacons-on-network`: the simulated bodies with every beacon's memory in
a mote on a UDP socket, reached by each robot's own CoAP client (hardware in the loop)."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import SCENARIOS, assert_one_error_line, beaconforage

pytestmark = pytest.mark.core

VALIDATION = SCENARIOS / "validation.toml"


def _run(tmp_path: Path, name: str, *args: str) -> tuple[str, bytes]:
    out = tmp_path / f"{name}.csv"
    result = beaconforage("run", VALIDATION, "--robots", "8", "--seed", "1", "--out", out, *args)
    assert result.returncode == 0, result.stderr
    return result.stdout, out.read_bytes()


def _figure(summary: str, name: str) -> int:
    """The number before `name` in a run's summary line."""
    return int(summary.split(f" {name}")[0].rsplit(" ", 1)[1])


def test_validation_with_its_beacons_on_the_network_is_the_in_process_run(tmp_path: Path) -> None:
    _, in_process = _run(tmp_path, "in-process")
    summary, on_network = _run(tmp_path, "network", "--beacons-on-network")
    assert on_network == in_process, "the same measurements, byte for byte"
    assert "28 motes on UDP;" in summary and " 0 lost;" in summary, summary
    # The datagrams sent are counted both ways, as the lost ones are: at least a request and
    # its answer for each exchange, not the robots' sends alone.
    assert _figure(summary, "datagrams on the radio") >= 2 * _figure(summary, "exchanges"), summary
    assert _figure(summary, "exchanges") > 1000, summary


def test_motes_exchanging_over_the_network_is_the_in_process_run(tmp_path: Path) -> None:
    """D56 on the network: each broadcast reaches its hearers as POST /b/offer."""
    exchange = ["--set", "exchange.period=5", "--set", "exchange.loss=0.2"]
    _, in_process = _run(tmp_path, "in-process", *exchange)
    _, on_network = _run(tmp_path, "network", "--beacons-on-network", *exchange)
    _, without = _run(tmp_path, "without")
    assert on_network == in_process, "the same measurements, byte for byte"
    assert in_process != without, "the exchange changed the run"


def test_a_lossy_radio_changes_the_run_and_the_run_is_still_a_function_of_its_seed(tmp_path: Path) -> None:
    faults = ["--beacons-on-network", "--loss", "0.3", "--duplication", "0.2", "--delay", "200"]
    _, perfect = _run(tmp_path, "perfect")
    summary, lossy = _run(tmp_path, "lossy", *faults)
    _, again = _run(tmp_path, "again", *faults)
    assert lossy == again
    assert lossy != perfect
    assert _figure(summary, "lost") > 100 and _figure(summary, "unanswered") > 10, summary
    doubled, _ = _run(tmp_path, "doubled", *faults, "--double-send")
    assert _figure(doubled, "unanswered") < _figure(summary, "unanswered") / 3, (doubled, summary)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--loss", "0.3"], "need --beacons-on-network"),
        (["--beacons-on-network", "--loss", "1.5"], "--loss 1.5"),
        (["--beacons-on-network", "--set", "p_unreliable=0.2"], "p_unreliable = 0.2"),
    ],
)
def test_network_options_a_run_cannot_take_are_one_line_errors(args: list[str], message: str) -> None:
    result = beaconforage("run", VALIDATION, "--steps", "10", *args)
    assert_one_error_line(result)
    assert message in result.stderr


def test_a_fault_campaign_reports_its_figures_and_no_broken_promise() -> None:
    result = beaconforage("mote", "campaign", "--rounds", "2000", "--loss", "0.4", "--duplication", "0.2")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("2,000 locks granted of "), result.stdout
    checks = [line.split(None, 1) for line in result.stdout.splitlines()[-5:]]
    assert [count for count, _ in checks] == ["0"] * 5, result.stdout
    assert "two robots believing they hold one lock" in result.stdout
    lost = int(result.stdout.split(" lost,")[0].rsplit(" ", 1)[1].replace(",", ""))
    sent = int(result.stdout.split(" datagrams,")[0].rsplit(" ", 1)[1].replace(",", ""))
    assert 0.37 < lost / sent < 0.43, result.stdout


def test_a_campaign_with_an_impossible_loss_is_a_one_line_error() -> None:
    assert_one_error_line(beaconforage("mote", "campaign", "--loss", "1"), "error: --loss 1.0: a probability from 0 up to (not including) 1")


def test_with_a_swarm_key_the_robots_sign_and_the_run_is_unchanged(tmp_path: Path) -> None:
    key_file = tmp_path / "swarm.key"
    key_file.write_text("5a" * 32 + "\n")
    key_file.chmod(0o600)
    _, in_process = _run(tmp_path, "in-process")
    summary, signed = _run(tmp_path, "signed", "--beacons-on-network", "--key-file", str(key_file))
    assert signed == in_process
    assert _figure(summary, "unanswered") == 0, summary


@pytest.mark.parametrize("command", [["mote", "campaign", "--rounds", "10"], ["run", "scenarios/validation.toml", "--beacons-on-network"]], ids=["campaign", "run"])
def test_a_delay_past_the_exchange_lifetime_is_refused(command: list[str]) -> None:
    # A copy that late passes the motes' duplicate tables as new; the campaign waited for ever.
    assert_one_error_line(
        beaconforage(*command, "--delay", "1000000"),
        "error: --delay 1000000: milliseconds from 0 to the exchange lifetime, 247000",
    )
