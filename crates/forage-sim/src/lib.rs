//! forage-sim: the simulated world the paper's controller runs in (SPEC sections 1, 4, 5).
//!
//! A continuous field with walls, robots as disks with differential drive, beacons with
//! their own memory, occlusion and unreliable motes, scheduled events and measurements.
//! It implements the controller's `Body` and `BeaconLink` ([`port`]); the controller
//! itself lives in forage-core. No I/O, no viewer, no wall clock: a run is a pure
//! function of its [`Scenario`] and seed.

mod contact;
pub mod events;
pub mod exchange;
#[cfg(any(test, feature = "fixtures"))]
pub mod fixtures;
pub mod grid;
pub mod measure;
pub mod motion;
pub mod port;
pub mod program;
pub mod scenario;
pub mod sensing;
pub mod simulation;
pub mod snapshot;
pub mod time_use;
pub mod walls;
pub mod world;

pub use measure::{columns, window_columns, Measurement};
pub use time_use::TimeUse;
pub use scenario::Scenario;
pub use simulation::Simulation;
pub use snapshot::{Layout, Snapshot};
pub use world::{SetupError, World};

#[cfg(test)]
mod tests;
