//! Measurements: the series a run reports (SPEC sections 5 and 6), with what the robots
//! did in each window: the algorithm's own counters and where the robots' time went.

use forage_core::{BeaconId, BeaconKind, Counters, Mode, Status};

use crate::time_use::TimeUse;
use crate::world::{Place, World};

/// The columns of the series before the time use and the counters.
const BASE_COLUMNS: [&str; 13] = [
    "step",
    "pellets_delivered",
    "pellets_window",
    "beacons_deployed",
    "beacons_inactive_in_field",
    "beacons_in_field",
    "beacons_carried",
    "beacons_in_dispenser",
    "beacons_removed",
    "robots_released",
    "robots_foraging",
    "robots_ferrying",
    "loop_iterations",
];

/// The measurement columns, in order; [`Measurement::values`] follows it. The time use
/// and the counters count their window, since the row before.
pub fn columns() -> Vec<&'static str> {
    [&BASE_COLUMNS[..], &TimeUse::NAMES[..], &Counters::NAMES[..]].concat()
}

/// The columns that count their window, since the row before; the others hold the state
/// at the row's step.
pub fn window_columns() -> Vec<&'static str> {
    [&["pellets_window"][..], &TimeUse::NAMES[..], &Counters::NAMES[..]].concat()
}

/// One row of the measurement series. Beacon counts cover regular beacons only; in the
/// field + carried + in the dispenser + removed is always the scenario's total.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Measurement {
    pub step: u64,
    /// Pellets delivered to the nest since the start.
    pub pellets_delivered: u64,
    /// Pellets delivered since the previous row (the paper's "past 15 minutes").
    pub pellets_window: u64,
    pub beacons_deployed: u64,
    pub beacons_inactive_in_field: u64,
    pub beacons_in_field: u64,
    pub beacons_carried: u64,
    pub beacons_in_dispenser: u64,
    pub beacons_removed: u64,
    pub robots_released: u64,
    pub robots_foraging: u64,
    pub robots_ferrying: u64,
    /// Top-level loop iterations completed, summed over robots (for the calibration).
    pub loop_iterations: u64,
    /// Where the robots' time went since the previous row.
    pub time_use: TimeUse,
    /// What the robots' controllers did since the previous row, summed over robots.
    pub counters: Counters,
}

/// The running totals a window is the difference of.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Totals {
    pub pellets_delivered: u64,
    pub time_use: TimeUse,
    pub counters: Counters,
}

impl Totals {
    /// The world's totals now.
    pub fn of(world: &World) -> Totals {
        let counters = world.robots.iter().fold(Counters::default(), |sum, r| sum.plus(&r.telemetry.counters));
        Totals { pellets_delivered: world.pellets_delivered, time_use: world.time_use, counters }
    }
}

impl Measurement {
    /// The world now; `previous` are the totals at the row before (zero for the first).
    pub fn of(world: &World, totals: &Totals, previous: &Totals) -> Measurement {
        let mut row = Measurement {
            step: world.step,
            pellets_delivered: totals.pellets_delivered,
            pellets_window: totals.pellets_delivered - previous.pellets_delivered,
            time_use: totals.time_use.since(&previous.time_use),
            counters: totals.counters.since(&previous.counters),
            ..Measurement::default()
        };
        for (id, beacon) in world.beacons.list.iter().enumerate().filter(|(_, b)| b.kind == BeaconKind::Regular) {
            match (beacon.place, world.beacons.status(BeaconId(id as u32))) {
                (Place::Field, Status::Deployed) => row.beacons_deployed += 1,
                (Place::Field, Status::Inactive) => row.beacons_inactive_in_field += 1,
                (Place::Carried(_), _) => row.beacons_carried += 1,
                (Place::Dispenser, _) => row.beacons_in_dispenser += 1,
                (Place::Removed, _) => row.beacons_removed += 1,
            }
        }
        row.beacons_in_field = row.beacons_deployed + row.beacons_inactive_in_field;
        for robot in world.robots.iter().filter(|r| r.released) {
            row.robots_released += 1;
            match robot.telemetry.mode {
                Mode::Foraging => row.robots_foraging += 1,
                Mode::Ferrying => row.robots_ferrying += 1,
            }
            row.loop_iterations += robot.telemetry.loop_iterations;
        }
        row
    }

    /// The row's values in [`columns`] order.
    pub fn values(&self) -> Vec<u64> {
        let base = [
            self.step,
            self.pellets_delivered,
            self.pellets_window,
            self.beacons_deployed,
            self.beacons_inactive_in_field,
            self.beacons_in_field,
            self.beacons_carried,
            self.beacons_in_dispenser,
            self.beacons_removed,
            self.robots_released,
            self.robots_foraging,
            self.robots_ferrying,
            self.loop_iterations,
        ];
        [&base[..], &self.time_use.values()[..], &self.counters.values()[..]].concat()
    }
}
