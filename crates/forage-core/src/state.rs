//! The robot's variables (SPEC section 2): what the controller keeps and its body reports,
//! in a module of their own so that the interfaces need not know the controller.

use crate::beacon::{BeaconId, Mode, RobotId};
use crate::counters::Counters;

/// The robot's variables (SPEC section 2), plus telemetry: its loop iterations and the
/// algorithm's counters.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotState {
    /// Lock holder id of this robot.
    pub id: RobotId,
    pub mode: Mode,
    /// Reward just received while ferrying.
    pub r_ferrying: f64,
    /// Reward just received while foraging.
    pub r_foraging: f64,
    /// Current beacon.
    pub c: Option<BeaconId>,
    /// Previous beacon.
    pub p: Option<BeaconId>,
    /// Next beacon.
    pub n: Option<BeaconId>,
    /// Explore hops left.
    pub countdown: u32,
    /// Did the last deployment fail?
    pub deploy_failed: bool,
    /// Beacons in the gripper (each locked by this robot).
    pub carrying: Vec<BeaconId>,
    /// Carrying a food pellet.
    pub food: bool,
    /// Completed iterations of the top-level loop (telemetry, for the calibration).
    pub loop_iterations: u64,
    /// What the algorithm did so far (telemetry).
    pub counters: Counters,
}

impl RobotState {
    /// The state at the start of a run: at the nest, just rewarded for ferrying.
    pub fn new(id: RobotId, reward: f64) -> Self {
        RobotState {
            id,
            mode: Mode::Foraging,
            r_ferrying: reward,
            r_foraging: 0.0,
            c: None,
            p: None,
            n: None,
            countdown: 0,
            deploy_failed: false,
            carrying: Vec::new(),
            food: false,
            loop_iterations: 0,
            counters: Counters::default(),
        }
    }
}
