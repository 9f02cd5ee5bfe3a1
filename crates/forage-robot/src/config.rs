//! The robot's configuration as the runtime receives it: `robot.toml` validated and
//! resolved by `beaconforage robot` (`python/beaconforage/robot.py`, which holds the
//! defaults and gives the errors that name file, key and value), handed over as JSON.
//! Every field is required here, so a default lives in one place only.
//!
//! Lengths are metres, speeds metres per second, angles radians.

use std::net::SocketAddr;
use std::path::PathBuf;

use forage_core::{BeaconId, BeaconKind, ControllerParams};
use forage_sim::scenario::{ControllerSpec, ProbabilitySpec};
use serde::Deserialize;

use crate::board::Geometry;
use crate::camera::{Intrinsics, TagTable};

/// The whole of a resolved `robot.toml`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    pub name: String,
    /// The robot's lock holder id at the beacons.
    pub robot_id: u32,
    /// Seeds the controller's and the body's random choices.
    pub seed: u64,
    /// Stop after this many seconds (None: until interrupted).
    pub seconds: Option<f64>,
    /// Stop once the controller has done this many iterations of TopLevel's loop.
    pub iterations: Option<u64>,
    pub body: BodyConfig,
    pub board: BoardConfig,
    pub camera: CameraConfig,
    pub beacons: Vec<BeaconEntry>,
    pub motes: MotesConfig,
    pub controller: ControllerConfig,
    /// A scenario's probabilities; the robot draws the controller's and `p_give_up` (the
    /// simulator's `p_occlude` and `p_unreliable` are 0: the world itself does that here).
    pub probabilities: ProbabilitySpec,
    pub telemetry: TelemetryConfig,
}

/// The robot's body and how its motor programs are carried out.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyConfig {
    pub wheel_base: f64,
    /// The body's radius (for views of the telemetry).
    pub radius: f64,
    pub ticks_per_m: u32,
    pub max_speed: f64,
    /// Wheel speed when driving straight.
    pub drive_speed: f64,
    /// Wheel speed when turning on the spot.
    pub turn_speed: f64,
    pub watchdog_ms: u16,
    /// Control loop rate: the controller is polled and the board read this often.
    pub control_hz: f64,
    /// Arrived at a beacon this close (centre to beacon).
    pub interaction_distance: f64,
    /// Centre to a beacon between the gripper's jaws.
    pub grip_distance: f64,
    /// The longest stretch driven between two sightings of a travel's target.
    pub travel_leg: f64,
    /// Backed off after a bump, then sidestepped by as much.
    pub bump_back_off: f64,
    /// A travel whose target is out of sight this long ends (LostSight).
    pub lost_sight_s: f64,
    /// A walk or a travel taking longer ends (TooLong, GaveUp).
    pub motion_timeout_s: f64,
    /// The spiral search's distance between turns grows by this each second leg.
    pub spiral_spacing: f64,
    /// Legs of the spiral search before it gives up.
    pub spiral_legs: u32,
}

impl BodyConfig {
    /// The board's share of it (`configure`).
    pub fn geometry(&self) -> Geometry {
        Geometry {
            ticks_per_m: self.ticks_per_m,
            wheel_base_mm: (self.wheel_base * 1000.0).round() as u16,
            max_speed_mm_s: (self.max_speed * 1000.0).round() as u16,
            watchdog_ms: self.watchdog_ms,
        }
    }
}

/// Where the motor board is: a serial port, or the firmware run in simavr (a bench rig).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardConfig {
    pub port: Option<String>,
    pub simulator: Option<SimulatorConfig>,
    /// How long to wait for the board's first answer (a Uno resets when its port opens).
    pub boot_s: f64,
}

/// board-sim (`firmware/board-sim`) running the firmware, on a pseudo-terminal.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulatorConfig {
    pub board_sim: PathBuf,
    pub firmware: PathBuf,
    /// Where the robot starts in the rendered world: x, y (m) and heading (rad).
    pub start: [f64; 3],
    /// A beacon lies between the jaws, so that the gripper closes on one (board-sim --beacon).
    pub beacon_in_jaws: bool,
}

/// The camera: where frames come from, its intrinsics and the tags it looks for.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub source: FrameSource,
    /// What `beaconforage camera calibrate` measured.
    pub lens: Intrinsics,
    /// The side of a tag's black square.
    pub tag_size: f64,
    /// How far ahead of the robot's centre the camera sits.
    pub forward: f64,
    /// The detector's threads.
    pub threads: u32,
}

impl CameraConfig {
    /// The horizontal field of view.
    pub fn field_of_view(&self) -> f64 {
        2.0 * libm::atan(f64::from(self.lens.width) / (2.0 * self.lens.fx))
    }
}

/// Where frames come from.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum FrameSource {
    /// A V4L2 capture device (`/dev/video0`).
    Device(PathBuf),
    /// Pictures in a directory, in name order (a recorded camera).
    Directory(PathBuf),
    /// The beacons' tags drawn at the pose board-sim reports (bench rig only).
    Rendered,
}

/// One beacon: its tags, its mote, and, for a rendered camera, where it stands.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BeaconEntry {
    pub beacon: u32,
    pub kind: Kind,
    pub tags: Vec<u32>,
    pub mote: SocketAddr,
    pub at: Option<[f64; 2]>,
}

/// A beacon's kind as written in `robot.toml`.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    Nest,
    Food,
    Regular,
}

impl From<Kind> for BeaconKind {
    fn from(kind: Kind) -> BeaconKind {
        match kind {
            Kind::Nest => BeaconKind::Nest,
            Kind::Food => BeaconKind::Food,
            Kind::Regular => BeaconKind::Regular,
        }
    }
}

/// The beacon motes' radio: docs/protocol.md's client settings.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotesConfig {
    /// The beacons' tick, in milliseconds (their key 12).
    pub tick_ms: u32,
    pub ack_timeout_ms: u32,
    pub max_retransmit: u32,
    pub double_send: bool,
    /// Lease asked for with every lock, in ticks.
    pub lease: u64,
    /// The swarm key, 64 hex digits, read from `key_file`.
    pub key: Option<String>,
    /// The robot's socket.
    pub bind: SocketAddr,
}

/// The controller's constants: a scenario's `[controller]`, with `beacons.range` as
/// `beacon_range` (in metres here) and the beacons the robot starts with.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    pub constants: ControllerSpec,
    pub beacon_range: f64,
    /// Beacons waiting at the nest for this robot to take (put in its gripper there).
    pub dispenser: Vec<u32>,
}

/// Where the robot's run is logged.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TelemetryConfig {
    /// One JSON frame a line, at every tick of the beacons' clock (docs/robot.md).
    pub log: PathBuf,
}

impl RobotConfig {
    /// The controller's parameters: the gripper holds one beacon.
    pub fn controller_params(&self) -> ControllerParams {
        let controller = &self.controller;
        controller.constants.params(&self.probabilities, controller.beacon_range, 1)
    }

    /// Which beacon wears which tag, and the camera's place on the robot.
    pub fn tag_table(&self) -> TagTable {
        let beacons = self
            .beacons
            .iter()
            .flat_map(|entry| entry.tags.iter().map(move |&tag| (tag, (BeaconId(entry.beacon), entry.kind.into()))))
            .collect();
        TagTable { beacons, camera_forward: self.camera.forward }
    }

    /// The swarm key's bytes, if there is one.
    pub fn key(&self) -> Result<Option<[u8; 32]>, String> {
        let Some(text) = self.motes.key.as_deref() else { return Ok(None) };
        let mut key = [0u8; 32];
        for (i, byte) in key.iter_mut().enumerate() {
            let digits = text.get(2 * i..2 * i + 2).filter(|_| text.len() == 64);
            *byte = digits
                .and_then(|digits| u8::from_str_radix(digits, 16).ok())
                .ok_or("motes.key: the swarm key is 64 hex digits")?;
        }
        Ok(Some(key))
    }
}
