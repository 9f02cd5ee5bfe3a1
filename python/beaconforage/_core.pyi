"""The Rust simulator (crates/forage-py), as seen from Python.

Use `beaconforage.run` rather than this module: it validates the scenario first and
returns the measurements as a DataFrame.
"""

from collections.abc import Callable
from ipaddress import IPv4Address, IPv6Address
from os import PathLike
from typing import Any, Final

MEASUREMENT_COLUMNS: Final[list[str]]
"""The columns of `Simulation.measurements()`, in order:

- `step`: the step the row was taken at (every multiple of `measure_every`, and the last).
- `pellets_delivered`: pellets delivered to the nest so far.
- `pellets_window`: pellets delivered in the last `measure_every` steps.
- `beacons_deployed`: beacons in the network (nest and food not counted).
- `beacons_inactive_in_field`: inactive beacons lying in the field.
- `beacons_in_field`: deployed plus inactive beacons lying in the field.
- `beacons_carried`: beacons robots are carrying.
- `beacons_in_dispenser`: beacons waiting in the nest's dispenser.
- `beacons_removed`: beacons gone for good (strip removal).
- `robots_released`: robots in the field so far.
- `robots_foraging`: released robots in FORAGING mode.
- `robots_ferrying`: released robots in FERRYING mode.
- `loop_iterations`: controller loop iterations so far, summed over all robots.

Then the columns of `MEASUREMENT_WINDOW_COLUMNS` after `pellets_window`: where the
robots' time went (`time_*`, `pellets_picked_up`, `trip_steps_*`) and the controllers'
counters (`deploy_tries` ... `panics_gave_up`), each counting the row's window;
docs/results-format.md describes every one.
"""

ALL_COAP_NODES: Final[str]
"""CoAP's IPv4 multicast group for discovery, "224.0.1.187:5683" (RFC 7252 section 12.8)."""

EXCHANGE_LIFETIME_MS: Final[int]
"""RFC 7252's EXCHANGE_LIFETIME in milliseconds: the longest a datagram may be delayed."""

DEFAULT_TICK_MS: Final[int]
"""A beacon tick in milliseconds, as the motes count time by default (docs/protocol.md)."""

ACK_TIMEOUT_MS: Final[int]
"""RFC 7252's ACK_TIMEOUT in milliseconds: a request's first wait for its answer."""

MAX_RETRANSMIT: Final[int]
"""RFC 7252's MAX_RETRANSMIT: how often a request is sent again before giving up."""

PROFILE_OPTIMISED: Final[bool]
"""Whether this build was optimised by the branch counts of `make build`'s training runs
(profile-guided optimisation: the same results, in less time; benches/RESULTS.md)."""

PROGRAMS: Final[list[str]]
"""What a robot's body is doing, by snapshot code (`layout()["programs"]`)."""

PLACES: Final[list[str]]
"""Where a beacon is, by snapshot code (`layout()["places"]`)."""

MEASUREMENT_WINDOW_COLUMNS: Final[list[str]]
"""The measurement columns that count the row's window (since the row before):
`pellets_window`, the time use and the counters. The others hold the state at the row's
step."""

class Simulation:
    """One run of a scenario with a seed; a pure function of the two."""

    def __init__(self, scenario: dict[str, Any], seed: int, network: dict[str, Any] | None = None) -> None:
        """Set the world up from a complete scenario dict (`Scenario.to_core()`).

        With `network` (`Network.to_core()`, forage-hil's `NetworkOptions`: `faults`, a
        dict of `loss`, `duplication` and `max_delay_ms`; `double_send`; `key`, the swarm
        key's 32 bytes or None) the beacons' memory lives in motes on UDP sockets of this machine
        and every robot's controller reaches them with its own CoAP client, through a
        radio with those faults (hardware in the loop, crates/forage-hil). The motes stop
        when the Simulation is dropped.

        Raises:
            ValueError: One line, if the scenario cannot be set up (e.g. the robots do
                not fit in the field, or asks for `p_unreliable` on the network), or the
                network's faults are out of range.
            OSError: If the motes' sockets cannot be had.
        """

    def radio_stats(self) -> dict[str, int]:
        """What went over the beacons' radio in process so far: `robot_exchanges` (the
        robots' calls to beacons: read, write, touch, lock, unlock, status; each a request
        and its answer), `mote_broadcasts` (mote-to-mote exchange, D56) and
        `exchange_updates` (broadcasts heard that changed the hearer's pheromones). With
        the beacons on the network the robots' calls go there (`network_stats`)."""

    def network_stats(self) -> dict[str, Any] | None:
        """With the beacons on the network: `motes`, how many; `links`, the robots' links
        summed (`exchanges`, `datagrams`, `no_replies`, lease `renewals` and `leases_lost`);
        and `radio`, the radio's (`sent`, `lost`, `duplicated`). None for an in-process run."""

    def advance(self, steps: int) -> None:
        """Run up to `steps` more steps, never past the scenario's `steps`.

        Releases the GIL while it runs, and takes it back every 50 ms to let Python
        handle signals: Ctrl-C raises KeyboardInterrupt within about that time, however
        many steps were asked for.
        """

    def state_digest(self) -> str:
        """SHA-256 (64 hex digits) of the whole state outside the controllers' coroutines:
        the world with its constants and random stream, every robot's mailbox and the
        measurements. Equal runs at equal steps have equal digests (checkpoints, D52)."""

    def amend(self, scenario: dict[str, Any]) -> None:
        """From now on, run under `scenario` (a fork, D52), if `fork_refusal` allows it.

        Raises:
            ValueError: `fork_refusal`'s reason, or with the beacons on the network.
        """

    @property
    def step(self) -> int:
        """Steps done so far."""

    @property
    def total_steps(self) -> int:
        """The scenario's `steps`: where `advance` stops."""

    @property
    def finished(self) -> bool:
        """Whether all the scenario's steps are done."""

    def measurements(self) -> dict[str, list[int]]:
        """The measurement rows taken so far, as columns in `MEASUREMENT_COLUMNS` order."""

    def layout(self) -> dict[str, Any]:
        """The stage a view draws on: `width`, `height`, `robot_radius`, `beacon_range`,
        `interaction_distance`, `nests` and `foods` as lists of (x, y, radius) at the start
        (beacons 0, 1, ... in that order), `walls` as segments (x1, y1, x2, y2) and
        `solid_walls` as polygons, the names of the `programs` and `places` codes used in
        snapshots, and the names of a snapshot's `activity` values."""

    def snapshot(self) -> dict[str, Any]:
        """The world now, for views: `step`, `pellets_delivered`, and `robots` and
        `beacons`, each a dict from field name to a list with one entry per robot or
        beacon (beacon lists are indexed by beacon id: the nests, the foods, then the
        regular beacons; 0 is the nest, 1 the food in the paper's world).

        Robot fields: `x`, `y`, `heading` (radians), `released`, `ferrying`, `food`,
        `beacons_carried`, `c`, `p`, `n` (beacon ids, -1 for none), `program` (an index
        into `layout()["programs"]`). Beacon fields: `id`, `kind` (0 nest, 1 food, 2
        regular), `x`, `y`, `place` (an index into `layout()["places"]`), `deployed`,
        `lock` (robot index, -1 for none), `disused`, `foraging`, `ferrying`,
        `wandering`. `activity`: what the robots did so far, one count per name in
        `layout()["activity"]` (the time use and the controllers' counters, the
        measurement series' window columns counted from step 0). Taking a snapshot
        changes nothing in the run.
        """

def fork_refusal(in_force: dict[str, Any], fork: dict[str, Any], at: int) -> str | None:
    """Why a run under the scenario `in_force`, at step `at`, cannot go on under `fork`
    (D52), or None: the first key a fork may not change (only `name`, `steps`, the events
    after `at`, `p_give_up`, `p_occlude`, `p_unreliable` and the `world` table may), with its
    new value and why; or events up to `at` changed, or `steps` not after `at`."""

def serve_motes(
    count: int,
    bind: tuple[IPv4Address | IPv6Address, int],
    ready: Callable[[list[str], str | None, int | None], object],
    seconds: float | None = None,
    tick_ms: int | None = None,
    key: bytes | None = None,
    open_reads: bool = True,
    group: tuple[IPv4Address, int] | None = None,
    state: str | PathLike[str] | None = None,
) -> None:
    """Serve `count` virtual beacon motes (docs/protocol.md) on consecutive UDP ports
    from `bind` (an address and its port; port 0 gives each a free port).

    Beacon i listens on port PORT + i: the landmarks first (0 the nest, 1 the food), the rest regular, all
    deployed with zero pheromones. With a `group` (an IPv4 multicast address and its
    port; `ALL_COAP_NODES` is CoAP's) the motes also answer discovery on it, joined on the
    interface of `bind`'s address; with None, unicast only. With a
    `state` file, its epoch goes up by one before serving and the fencing tokens are
    `epoch << 32 | counter`; without one they start at 1. `ready` is called with the
    addresses ("HOST:PORT", in beacon id order), the group's ("ADDR:PORT", or None) and
    the epoch (None without `state`) once every socket is bound. Serves until `seconds`
    pass (None, or more than the clock can hold: until interrupted; NaN or negative
    raises ValueError before anything is bound), without holding the GIL; a signal's exception
    (KeyboardInterrupt) stops the motes and is raised. A port in use, an address not of
    this machine, a group that cannot be joined or a state file that cannot be read or
    holds no epoch raises OSError naming it; an IPv6 `group`, ValueError.
    `tick_ms` is the beacon tick (default 1125 ms).

    `key` (32 bytes) is the swarm key of docs/protocol.md section 9: every mote then
    answers a write, lock, release, status or touch without a valid tag with 4.01, and
    reads too when `open_reads` is False. A key of another length, or `open_reads=False`
    without a key, raises ValueError."""


def run_campaign(
    robots: int,
    beacons: int,
    rounds: int,
    faults: dict[str, Any],
    double_send: bool,
    seed: int,
) -> dict[str, Any]:
    """A fault campaign (crates/forage-mote/src/campaign.rs): `robots` CoAP clients contend
    for `beacons` motes over a simulated radio with these `faults` (`Faults.model_dump()`:
    `loss`, `duplication`, `max_delay_ms`) until `rounds` locks were granted, half the
    rounds locked writes and half the paper's unlocked updates. Returns its report
    (`CampaignReport`: `locks_granted`, `double_holders`, `false_holders`,
    `writes_applied_twice`, `acknowledged_writes_lost`, `beacons_miscounted`,
    `longest_step_ms`, `virtual_ms`, ..., `radio` and `links` as in
    `Simulation.network_stats`) and `holds`: no promise broken. Runs without the GIL.

    Raises:
        ValueError: A probability out of range, or no robot or beacon.
    """
