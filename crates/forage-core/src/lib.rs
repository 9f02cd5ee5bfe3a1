//! forage-core: the beacon foraging algorithm of "Swarm Robot Foraging with Wireless Sensor
//! Motes" (AAMAS 2015), as SPEC.md section 3 orders it.
//!
//! What this crate does not do: physics, I/O, threads, Python, OS entropy. It meets the
//! world only through the [`Body`] and [`BeaconLink`] traits, so the same controller drives
//! simulated and real robots.

pub mod beacon;
pub mod controller;
pub mod counters;
pub mod geometry;
pub mod interfaces;
pub mod params;
pub mod state;

pub use beacon::{
    BeaconConfig, BeaconId, BeaconKind, BeaconMemory, BeaconReading, LinkError, Mode, Pheromones, RobotId,
    Status, Tick,
};
pub use counters::{Counters, Unmet};
pub use controller::{rand_with, rng_stream, Controller, Neighbor, Survey};
pub use state::RobotState;
pub use geometry::Vec2;
pub use interfaces::{BeaconLink, Body, Sighting, Travel, Walk};
pub use params::{AcquireParams, ControllerParams, DeployParams, ExploreParams};

#[cfg(test)]
mod tests;
