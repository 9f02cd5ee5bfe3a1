//! Motor programs: what a robot's body is doing, step after step, with each program's own
//! state. `motion` advances them and `sensing` checks their sight; the world starts them.

use forage_core::{BeaconId, Vec2};

use crate::port::Reply;

/// What a robot's body is doing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Program {
    /// Not started: its controller has not been polled yet.
    Idle,
    /// Turning a full circle to survey (D3).
    Look { steps_left: u32 },
    Travel(TravelState),
    /// To a point, going around robots; an obstacle at the point, or a wall or landmark
    /// in the way, stops it (D30), and so does its longest time (D51).
    Walk { target: Vec2, route: Route, steps: u64 },
    Spiral(SpiralState),
    /// A `Look` ended; the sightings are taken when the controller resumes.
    Looked,
    /// Ended with this reply, delivered when the controller resumes.
    Finished(Reply),
}

/// A GoTo under way.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TravelState {
    pub target: BeaconId,
    /// Steps to the next sight check (D21).
    pub until_sight_check: u64,
    /// Steps left waiting for a lost target to reappear (D9).
    pub waiting: Option<u64>,
    pub route: Route,
}

impl TravelState {
    /// A trip to `target` that has just begun, its first sight check `sight_check_interval`
    /// steps away.
    pub fn new(target: BeaconId, sight_check_interval: u64) -> Self {
        TravelState { target, until_sight_check: sight_check_interval, waiting: None, route: Route::default() }
    }
}

/// Steering on the way to a goal, going around robots in the way (D25).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Route {
    /// Going around a robot after a bump.
    pub detour: Option<Detour>,
}

/// A sidestep: drive along `direction` (a unit vector) for `distance_left`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detour {
    pub direction: Vec2,
    pub distance_left: f64,
}

/// A panic spiral under way (D13).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpiralState {
    /// Stop for a deployed beacon other than this one.
    pub ignore: Option<BeaconId>,
    /// Total angle turned; the spiral's radius grows one diameter per full turn.
    pub turned: f64,
    pub steps: u64,
}

impl SpiralState {
    /// A spiral that has just begun.
    pub fn new(ignore: Option<BeaconId>) -> Self {
        SpiralState { ignore, turned: 0.0, steps: 0 }
    }
}
