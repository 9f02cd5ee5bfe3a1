//! The controller's [`Body`] on a real robot: motor programs carried out by the motor board
//! (docs/motor-board.md), beacons seen by the camera (docs/camera.md), the pose kept by
//! odometry. Each motor program is a loop that gives a command and then waits, a control
//! period at a time, for the board to report it done; the control loop
//! ([`crate::runtime`]) reads the board once every period, before it polls the controller.
//!
//! What a real body cannot know, it approximates (docs/robot.md): a bump is a wall or a
//! robot alike, and a spiral search stops at any beacon in sight, deployed or not.

use std::cell::{Ref, RefCell, RefMut};
use std::collections::BTreeMap;
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, TAU};
use std::future::Future;
use std::pin::Pin;
use std::rc::Rc;
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use forage_core::geometry::wrap_angle;
use forage_core::{rand_with, BeaconId, BeaconKind, Body, RobotState, Sighting, Travel, Vec2, Walk};
use rand_chacha::ChaCha8Rng;

use crate::board::Board;
use crate::camera::{Detector, GrayImage, Intrinsics, TagTable, Undistorter};
use crate::config::{BodyConfig, RobotConfig};
use crate::motor_board::{Command, Gripper, Motion, Sensors};

/// Where frames come from.
pub trait Camera {
    /// The newest frame.
    fn frame(&mut self) -> Result<GrayImage, String>;
}

/// The robot's pose by odometry, in the frame of its start (metres, radians).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub heading: f64,
}

impl Pose {
    /// Where a point at `offset` in the robot's frame is in the start's frame.
    pub fn place(&self, offset: Vec2) -> Vec2 {
        Vec2::new(self.x, self.y) + offset.turned(Vec2::from_angle(self.heading))
    }

    /// Where a point of the start's frame is in the robot's frame: `place` undone.
    pub fn offset_of(&self, point: Vec2) -> Vec2 {
        (point - Vec2::new(self.x, self.y)).turned(Vec2::from_angle(-self.heading))
    }
}

/// What the body is doing, as telemetry names it (the simulator's program names,
/// `forage_sim::snapshot::PROGRAMS`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activity {
    Starting,
    Surveying,
    Travelling,
    Walking,
    Spiralling,
}

impl Activity {
    pub const ALL: [Activity; 5] =
        [Activity::Starting, Activity::Surveying, Activity::Travelling, Activity::Walking, Activity::Spiralling];

    pub fn name(self) -> &'static str {
        match self {
            Activity::Starting => "starting",
            Activity::Surveying => "surveying",
            Activity::Travelling => "travelling",
            Activity::Walking => "walking",
            Activity::Spiralling => "spiralling",
        }
    }
}

/// The robot's hardware (board, camera, detector) and what the control loop and the body
/// share besides: the pose, the controller's last report, the beacons seen, the food.
/// Borrowed only between two awaits, never across one.
pub struct Hardware {
    board: Board,
    camera: Box<dyn Camera>,
    detector: Detector,
    undistorter: Option<Undistorter>,
    intrinsics: Intrinsics,
    tags: TagTable,
    ticks_per_m: f64,
    wheel_base: f64,
    counted: Option<(i32, i32)>,
    /// The board's last reading.
    pub sensors: Option<Sensors>,
    pub pose: Pose,
    /// The first hardware failure; the control loop stops on it.
    pub failure: Option<String>,
    /// The controller's state as last reported.
    pub state: Option<RobotState>,
    pub activity: Activity,
    /// Where each beacon was last seen, in the start's frame, and its kind.
    pub seen: BTreeMap<BeaconId, (Vec2, BeaconKind)>,
    pub beacons_carried: u32,
    pub pellet: bool,
    pub pellets_delivered: u64,
}

impl Hardware {
    /// The board (already configured) and camera of a robot of `config`.
    pub fn new(board: Board, camera: Box<dyn Camera>, config: &RobotConfig) -> Hardware {
        let lens = config.camera.lens;
        let undistorter = (lens.distortion != [0.0; 5]).then(|| Undistorter::new(&lens));
        Hardware {
            board,
            camera,
            detector: Detector::new(config.camera.tag_size, config.camera.threads),
            undistorter,
            intrinsics: lens.pinhole(),
            tags: config.tag_table(),
            ticks_per_m: f64::from(config.body.ticks_per_m),
            wheel_base: config.body.wheel_base,
            counted: None,
            sensors: None,
            pose: Pose::default(),
            failure: None,
            state: None,
            activity: Activity::Starting,
            seen: BTreeMap::new(),
            beacons_carried: 0,
            pellet: false,
            pellets_delivered: 0,
        }
    }

    /// Read the board (which also feeds its watchdog) and move the pose by the wheels' ticks.
    pub fn sense(&mut self) {
        match self.board.sense() {
            Ok(sensors) => {
                let now = (sensors.left_ticks, sensors.right_ticks);
                if let Some((left, right)) = self.counted {
                    let left = f64::from(now.0.wrapping_sub(left)) / self.ticks_per_m;
                    let right = f64::from(now.1.wrapping_sub(right)) / self.ticks_per_m;
                    let (forward, turn) = ((left + right) / 2.0, (right - left) / self.wheel_base);
                    let middle = self.pose.heading + turn / 2.0;
                    self.pose.x += forward * libm::cos(middle);
                    self.pose.y += forward * libm::sin(middle);
                    self.pose.heading = wrap_angle(self.pose.heading + turn);
                }
                self.counted = Some(now);
                self.sensors = Some(sensors);
            }
            Err(error) => self.fail(error.to_string()),
        }
    }

    /// Give the board `command`; false (and the failure kept) if it did not take it.
    pub fn command(&mut self, command: Command) -> bool {
        match self.board.done(&command) {
            Ok(()) => true,
            Err(error) => {
                self.fail(error.to_string());
                false
            }
        }
    }

    /// The beacons in the camera's view now, in the robot's frame.
    fn sightings(&mut self) -> Vec<Sighting> {
        let frame = match self.camera.frame() {
            Ok(frame) => frame,
            Err(error) => {
                self.fail(format!("camera: {error}"));
                return Vec::new();
            }
        };
        let frame = match &self.undistorter {
            Some(undistorter) => undistorter.undistort(&frame),
            None => frame,
        };
        let sightings = self.tags.sightings(&self.detector.detect(&frame, &self.intrinsics));
        for sighting in &sightings {
            self.seen.insert(sighting.beacon, (self.pose.place(sighting.offset), sighting.kind));
        }
        sightings
    }

    fn fail(&mut self, failure: String) {
        self.failure.get_or_insert(failure);
    }

    fn moving(&self) -> bool {
        self.sensors.is_some_and(|s| matches!(s.motion, Motion::Driving | Motion::Turning | Motion::Wheels))
    }
}

/// Ready at its second poll: the rest of the control period belongs to the loop.
#[derive(Default)]
struct NextPeriod(bool);

impl Future for NextPeriod {
    type Output = ();
    fn poll(mut self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<()> {
        if self.0 {
            Poll::Ready(())
        } else {
            self.0 = true;
            Poll::Pending
        }
    }
}

/// How a motor program of the board ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Outcome {
    Done,
    Bumped,
    /// Not done within the motion timeout (then stopped), or the hardware failed.
    Failed,
}

/// The controller's body over [`Hardware`].
pub struct RobotBody {
    hardware: Rc<RefCell<Hardware>>,
    config: BodyConfig,
    field_of_view: f64,
    p_give_up: f64,
    rng: ChaCha8Rng,
    dispenser: Vec<BeaconId>,
    carrying: Vec<BeaconId>,
}

impl RobotBody {
    /// The body of a robot of `config` over `hardware`, drawing its choices from `rng`.
    pub fn new(hardware: Rc<RefCell<Hardware>>, config: &RobotConfig, rng: ChaCha8Rng) -> RobotBody {
        RobotBody {
            hardware,
            config: config.body.clone(),
            field_of_view: config.camera.field_of_view(),
            p_give_up: config.probabilities.p_give_up,
            rng,
            dispenser: config.controller.dispenser.iter().rev().map(|&id| BeaconId(id)).collect(),
            carrying: Vec::new(),
        }
    }

    fn hardware(&self) -> RefMut<'_, Hardware> {
        self.hardware.borrow_mut()
    }

    fn read(&self) -> Ref<'_, Hardware> {
        self.hardware.borrow()
    }

    fn failed(&self) -> bool {
        self.read().failure.is_some()
    }

    fn busy(&mut self, activity: Activity) {
        self.hardware().activity = activity;
    }

    /// Once the hardware has failed, wait for good: the control loop stops at its next
    /// check, rather than the controller going round without ever yielding to it.
    async fn halt_if_failed(&self) {
        if self.failed() {
            std::future::pending::<()>().await;
        }
    }

    /// Give `command` and wait until the board reports its motion over.
    async fn perform(&mut self, command: Command) -> Outcome {
        self.halt_if_failed().await;
        if !self.hardware().command(command) {
            self.halt_if_failed().await;
        }
        let deadline = Instant::now() + Duration::from_secs_f64(self.config.motion_timeout_s);
        loop {
            NextPeriod::default().await;
            let hardware = self.read();
            if hardware.failure.is_some() {
                return Outcome::Failed;
            }
            if !hardware.moving() {
                // Stopped by the watchdog (the loop stalled), or idle (the board was reset):
                // the motion was not carried out.
                return match hardware.sensors.map(|s| s.motion) {
                    Some(Motion::Done) => Outcome::Done,
                    Some(Motion::Bumped) => Outcome::Bumped,
                    _ => Outcome::Failed,
                };
            }
            drop(hardware);
            if Instant::now() > deadline {
                self.hardware().command(Command::Stop);
                return Outcome::Failed;
            }
        }
    }

    async fn turn(&mut self, angle: f64) -> Outcome {
        if angle.abs() < 0.01 {
            return Outcome::Done;
        }
        let speed_mm_s = (self.config.turn_speed * 1000.0).round() as u16;
        self.perform(Command::Turn { angle_mrad: (angle * 1000.0).round() as i32, speed_mm_s }).await
    }

    async fn drive(&mut self, distance: f64) -> Outcome {
        if distance.abs() < 0.005 {
            return Outcome::Done;
        }
        let speed_mm_s = (self.config.drive_speed * 1000.0).round() as u16;
        self.perform(Command::Drive { distance_mm: (distance * 1000.0).round() as i32, speed_mm_s }).await
    }

    /// Work the gripper and wait until it is still; where it ended.
    async fn grip(&mut self, close: bool) -> Option<Gripper> {
        self.halt_if_failed().await;
        if !self.hardware().command(Command::Gripper { close }) {
            self.halt_if_failed().await;
        }
        let deadline = Instant::now() + Duration::from_secs(3);
        loop {
            NextPeriod::default().await;
            let gripper = self.read().sensors.map(|s| s.gripper)?;
            let settled = if close { gripper != Gripper::Moving && gripper != Gripper::Open } else { gripper == Gripper::Open };
            if settled || self.failed() || Instant::now() > deadline {
                return Some(gripper);
            }
        }
    }

    /// After a bump: back off, and then, unless the robot gives up (P_give_up), step aside
    /// to the left or the right. True if it gives up.
    async fn get_around(&mut self) -> bool {
        self.drive(-self.config.bump_back_off).await;
        if rand_with(&mut self.rng, self.p_give_up) {
            return true;
        }
        let side = if rand_with(&mut self.rng, 0.5) { FRAC_PI_4 } else { -FRAC_PI_4 };
        self.turn(side).await;
        self.drive(self.config.bump_back_off).await;
        self.turn(-side).await;
        false
    }

    /// The gripper took `taken` or let `let_go` go.
    fn carry(&mut self, taken: Option<BeaconId>, let_go: Option<BeaconId>) {
        self.carrying.extend(taken);
        self.carrying.retain(|&b| Some(b) != let_go);
        self.hardware().beacons_carried = self.carrying.len() as u32;
    }

    /// Where `beacon` is: in the camera's view now, or where odometry says it was last
    /// seen once the robot has turned that way, or else found by a look around.
    async fn find(&mut self, beacon: BeaconId) -> Option<Vec2> {
        if let Some(sighting) = self.hardware().sightings().into_iter().find(|s| s.beacon == beacon) {
            return Some(sighting.offset);
        }
        let remembered = {
            let hardware = self.read();
            hardware.seen.get(&beacon).map(|&(at, _)| hardware.pose.offset_of(at))
        };
        if let Some(offset) = remembered {
            if offset.angle().abs() > 0.5 * self.field_of_view * 0.8 {
                self.turn(offset.angle()).await;
                if let Some(sighting) = self.hardware().sightings().into_iter().find(|s| s.beacon == beacon) {
                    return Some(sighting.offset);
                }
            }
        }
        let mut seen = Vec::new();
        self.look(&mut seen).await;
        seen.iter().find(|s| s.beacon == beacon).map(|s| s.offset)
    }
}

impl Body for RobotBody {
    /// A full turn in stops a field of view apart, less a fifth for overlap, a frame at
    /// each; a beacon seen in several keeps the sighting nearest the picture's middle.
    async fn look(&mut self, seen: &mut Vec<Sighting>) {
        seen.clear();
        self.halt_if_failed().await;
        self.busy(Activity::Surveying);
        let stops = (TAU / (0.8 * self.field_of_view)).ceil().max(1.0) as usize;
        let step = TAU / stops as f64;
        let start = self.read().pose.heading;
        let mut best: BTreeMap<BeaconId, (Sighting, f64)> = BTreeMap::new();
        for stop in 0..stops {
            if stop > 0 && self.turn(step).await == Outcome::Failed {
                break;
            }
            let turned = wrap_angle(self.read().pose.heading - start);
            let sightings = self.hardware().sightings();
            for sighting in sightings {
                let off_centre = sighting.offset.angle().abs();
                let offset = sighting.offset.turned(Vec2::from_angle(turned));
                let better = best.get(&sighting.beacon).is_none_or(|&(_, kept)| off_centre < kept);
                if better {
                    best.insert(sighting.beacon, (Sighting { offset, ..sighting }, off_centre));
                }
            }
        }
        self.turn(step).await; // the last stop's turn: round to where the look began
        let residual = wrap_angle(self.read().pose.heading - start);
        let back = Vec2::from_angle(-residual);
        seen.extend(best.into_values().map(|(s, _)| Sighting { offset: s.offset.turned(back), ..s }));
    }

    /// Legs of at most `travel_leg` towards the beacon's latest sighting, stopping short by
    /// the interaction distance; bumps are got around (or given up, P_give_up).
    async fn travel_to(&mut self, beacon: BeaconId) -> Travel {
        self.busy(Activity::Travelling);
        let started = Instant::now();
        let mut last_seen: Option<Instant> = None;
        loop {
            if self.failed() || started.elapsed().as_secs_f64() > self.config.motion_timeout_s {
                return Travel::GaveUp;
            }
            let Some(offset) = self.find(beacon).await else {
                match last_seen {
                    None => return Travel::TargetGone, // not in sight from the start
                    Some(seen) if seen.elapsed().as_secs_f64() > self.config.lost_sight_s => return Travel::LostSight,
                    Some(_) => continue,
                }
            };
            last_seen = Some(Instant::now());
            let distance = offset.length();
            if distance <= self.config.interaction_distance {
                return Travel::Arrived;
            }
            self.busy(Activity::Travelling);
            self.turn(offset.angle()).await;
            let leg = (distance - 0.8 * self.config.interaction_distance).min(self.config.travel_leg);
            if self.drive(leg).await == Outcome::Bumped && self.get_around().await {
                return Travel::GaveUp;
            }
        }
    }

    /// Turn towards the point and drive to it; a bump ends the walk where the robot is.
    async fn walk_to(&mut self, offset: Vec2) -> Walk {
        self.busy(Activity::Walking);
        if self.turn(offset.angle()).await == Outcome::Failed {
            return Walk::TooLong;
        }
        match self.drive(offset.length()).await {
            Outcome::Done => Walk::Arrived,
            Outcome::Bumped => Walk::Wall, // bump switches cannot tell a robot from a wall
            Outcome::Failed => Walk::TooLong,
        }
    }

    /// A square spiral, a look at each corner, until a beacon other than `ignore` and
    /// those carried is in sight.
    async fn spiral_search(&mut self, ignore: Option<BeaconId>) -> bool {
        let mut seen = Vec::new();
        for leg in 0..self.config.spiral_legs {
            self.look(&mut seen).await;
            if seen.iter().any(|s| Some(s.beacon) != ignore && !self.carrying.contains(&s.beacon)) {
                return true;
            }
            if self.failed() {
                return false;
            }
            self.busy(Activity::Spiralling);
            self.turn(FRAC_PI_2).await;
            let length = self.config.spiral_spacing * f64::from(leg / 2 + 1);
            if self.drive(length).await == Outcome::Bumped {
                self.drive(-self.config.bump_back_off).await;
            }
        }
        false
    }

    /// Line up with the beacon, drive it between the jaws and close them.
    async fn pick_up(&mut self, beacon: BeaconId) -> bool {
        let Some(offset) = self.find(beacon).await else { return false };
        if offset.length() > 1.5 * self.config.interaction_distance {
            return false;
        }
        self.turn(offset.angle()).await;
        self.drive(offset.length() - self.config.grip_distance).await;
        if self.grip(true).await == Some(Gripper::Holding) {
            self.carry(Some(beacon), None);
            return true;
        }
        self.grip(false).await;
        false
    }

    /// Open the jaws and back away from the beacon.
    async fn put_down(&mut self, beacon: BeaconId) {
        self.grip(false).await;
        self.carry(None, Some(beacon));
        self.drive(-self.config.grip_distance).await;
    }

    /// The dispenser is a person at the nest who puts the next beacon of the configured
    /// list between the jaws: close them, and take it if they hold something.
    async fn take_from_dispenser(&mut self) -> Option<BeaconId> {
        let beacon = self.dispenser.pop()?;
        if self.grip(true).await == Some(Gripper::Holding) {
            self.carry(Some(beacon), None);
            return Some(beacon);
        }
        self.grip(false).await;
        self.dispenser.push(beacon);
        None
    }

    async fn dispenser_has_beacons(&mut self) -> bool {
        !self.dispenser.is_empty()
    }

    async fn return_to_dispenser(&mut self, beacon: BeaconId) {
        self.grip(false).await;
        self.carry(None, Some(beacon));
        self.dispenser.push(beacon);
    }

    /// Food is a count, as in the simulator: the robot takes a pellet at the food beacon.
    async fn pick_up_food(&mut self) {
        self.hardware().pellet = true;
    }

    async fn drop_food(&mut self) -> bool {
        let mut hardware = self.hardware();
        let delivered = std::mem::take(&mut hardware.pellet);
        hardware.pellets_delivered += u64::from(delivered);
        delivered
    }

    fn report(&mut self, state: &RobotState) {
        self.hardware().state = Some(state.clone());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn telemetry_names_the_bodys_work_as_the_simulators_snapshots_do() {
        for activity in Activity::ALL {
            assert!(forage_sim::snapshot::PROGRAMS.contains(&activity.name()), "{activity:?}");
        }
    }

    #[test]
    fn a_pose_places_an_offset_in_the_start_frame() {
        let pose = Pose { x: 1.0, y: 2.0, heading: FRAC_PI_2 };
        let placed = pose.place(Vec2::new(1.0, 0.5)); // 1 ahead (north), 0.5 left (west)
        assert!((placed.x - 0.5).abs() < 1e-12 && (placed.y - 3.0).abs() < 1e-12, "{placed:?}");
        let back = pose.offset_of(placed);
        assert!((back.x - 1.0).abs() < 1e-12 && (back.y - 0.5).abs() < 1e-12, "{back:?}");
    }
}
