//! The two interfaces through which the controller meets the world (DESIGN 1.1).
//!
//! A [`Body`] runs motor programs that take time and can fail; a [`BeaconLink`] reads and
//! writes beacon memory over some radio. The simulator implements both; a real robot
//! implements the body with motors and camera and the link with messages to motes.
//! Methods are `async` because on hardware and in the simulator alike they finish later.
#![allow(async_fn_in_trait)] // The controller is polled on one thread: no Send bound wanted.

use crate::beacon::{BeaconId, BeaconKind, BeaconReading, LinkError, Pheromones, Status};
use crate::state::RobotState;
use crate::geometry::Vec2;

/// One beacon the robot saw while looking around.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sighting {
    pub beacon: BeaconId,
    pub kind: BeaconKind,
    /// Where the beacon is, relative to the robot, in the robot's frame (x ahead, y left).
    pub offset: Vec2,
}

/// How a trip to a beacon ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Travel {
    /// Within interaction distance of the beacon.
    Arrived,
    /// The beacon stayed out of sight for the lost-sight wait (D9, D21).
    LostSight,
    /// Gave up after bumping into a robot (P_give_up).
    GaveUp,
    /// The beacon is no longer in the field within range: carried off, removed or moved
    /// away (D21).
    TargetGone,
}

/// How a walk to a point ended; every way but `Arrived` leaves the robot where it
/// stopped, short of the point (D30).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Walk {
    Arrived,
    /// A robot stands on the point.
    RobotOnSpot,
    /// A wall or a landmark is in the way.
    Wall,
    /// Gave up after bumping into a robot on the way (P_give_up, in D30's first reading).
    GaveUp,
    /// Not there after the walk's longest time (D51).
    TooLong,
}

/// The robot's motors, gripper and eyes.
pub trait Body {
    /// Turn a full circle and list every beacon seen, deployed or not (D3); `seen` is
    /// cleared first. Occluded beacons are missing.
    async fn look(&mut self, seen: &mut Vec<Sighting>);
    /// Travel to within interaction distance of `beacon`, going around robots in the way.
    async fn travel_to(&mut self, beacon: BeaconId) -> Travel;
    /// Walk to `offset` (robot frame, as of the call), going around robots on the way;
    /// stop where an obstacle blocks the point.
    async fn walk_to(&mut self, offset: Vec2) -> Walk;
    /// Spiral outwards until a deployed beacon other than `ignore` is in sight (D13);
    /// false if the search gave up.
    async fn spiral_search(&mut self, ignore: Option<BeaconId>) -> bool;
    /// Grip the beacon at hand; false if it is not within reach or not free to take.
    async fn pick_up(&mut self, beacon: BeaconId) -> bool;
    /// Put the carried `beacon` down where the robot stands.
    async fn put_down(&mut self, beacon: BeaconId);
    /// At the nest: take a new beacon from the dispenser, if it holds one.
    async fn take_from_dispenser(&mut self) -> Option<BeaconId>;
    /// At the nest: is there a beacon in the dispenser (D4)?
    async fn dispenser_has_beacons(&mut self) -> bool;
    /// At the nest: put the carried `beacon` back into the dispenser.
    async fn return_to_dispenser(&mut self, beacon: BeaconId);
    /// At the food: pick up one pellet.
    async fn pick_up_food(&mut self);
    /// At the nest: drop the pellet carried, if any; true if one was delivered.
    async fn drop_food(&mut self) -> bool;
    /// Telemetry: the controller's state as it starts a motor program (a real robot
    /// shows it on its display; the simulator's measurements and viewer read it).
    fn report(&mut self, state: &RobotState);
}

/// Radio access to beacon memory. Every operation can fail; none blocks forever.
pub trait BeaconLink {
    /// Read a beacon's whole state.
    async fn read(&mut self, beacon: BeaconId) -> Result<BeaconReading, LinkError>;
    /// Replace a beacon's pheromones if it is still at `expected_version`.
    async fn write_pheromones(
        &mut self,
        beacon: BeaconId,
        pheromones: Pheromones,
        expected_version: u64,
    ) -> Result<(), LinkError>;
    /// UpdateLastUsed.
    async fn touch(&mut self, beacon: BeaconId) -> Result<(), LinkError>;
    /// Take the beacon's lock for this robot; `Ok(false)` if another robot holds it.
    async fn lock(&mut self, beacon: BeaconId) -> Result<bool, LinkError>;
    /// Release this robot's lock on the beacon (idempotent).
    async fn unlock(&mut self, beacon: BeaconId) -> Result<(), LinkError>;
    /// Deploy (`Deployed`) or retire (`Inactive`, which resets the pheromones).
    async fn set_status(&mut self, beacon: BeaconId, status: Status) -> Result<(), LinkError>;
}
