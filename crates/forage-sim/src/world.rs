//! The simulated world: field, landmarks, robots and beacons, and the world's answers to
//! the controllers' requests (the simulated body and beacon link).

use forage_core::{
    rand_with, rng_stream, BeaconConfig, BeaconId, BeaconKind, BeaconMemory, Pheromones, RobotId, Status, Tick,
    Travel, Vec2, Walk,
};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

use crate::grid::Grid;
use crate::time_use::TimeUse;
use crate::program::{Program, Route, SpiralState, TravelState};
use crate::port::{Reply, Request, Telemetry};
use crate::scenario::{BeaconSpec, ControllerSpec, ExchangeSpec, FieldSpec, PlacedStatus, ProbabilitySpec, Release, RobotSpec, Scenario, WorldSpec};
use crate::walls::Walls;

/// Where a beacon is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Place {
    /// Lying in the field, deployed or inactive.
    Field,
    /// In the gripper of this robot. D34: it keeps its memory and status, but no survey
    /// sees it: it is not in the field.
    Carried(RobotId),
    /// Waiting in the nest's dispenser.
    Dispenser,
    /// Gone for good (strip removal).
    Removed,
}

/// One beacon: a mote with its memory, somewhere.
#[derive(Clone, Debug)]
pub struct Beacon {
    pub kind: BeaconKind,
    /// Last position in the field (meaningless while carried or in the dispenser).
    pub position: Vec2,
    /// 0 for regular beacons (points robots drive over); the disk radius of a landmark.
    pub radius: f64,
    pub place: Place,
    /// Broadcasts its mote sent to others (mote-to-mote exchange, D56).
    pub broadcasts: u64,
    /// The mote's memory, unless it lives in [`Beacons::remote`]: read it through
    /// [`Beacons::memory`].
    memory: BeaconMemory,
}

/// Beacon memory kept outside the world, in motes reached over a network (hardware in
/// the loop). Robots reach it through their own beacon links; the world only observes it
/// (sensing, measurements, views) and acts on it as the nest's dispenser does (retire a
/// returned beacon) and as strip removal does (the mote falls silent).
pub trait RemoteBeacons: Send + Sync + std::fmt::Debug {
    /// A new step: the beacons' clocks read `now`, and the robots' radios do their
    /// background work (lease renewal).
    fn tick(&self, now: Tick);
    /// The beacon's memory as its mote holds it now.
    fn memory(&self, beacon: BeaconId) -> BeaconMemory;
    /// The dispenser retires a beacon put back into it.
    fn retire(&self, beacon: BeaconId, now: Tick);
    /// The beacon is gone for good: its mote answers no one any more.
    fn remove(&self, beacon: BeaconId);
    /// Mote-to-mote exchange (D56): a neighbour's broadcast `offer` reaches the beacon's
    /// mote, over the beacon protocol; true if the mote's pheromones changed.
    fn offer(&self, beacon: BeaconId, offer: Pheromones) -> bool;
}

/// Every beacon of the run; ids index `list` and stay valid for the whole run. The
/// landmarks come first, the nests and then the foods (the paper's one nest is beacon 0,
/// its food beacon 1); regular beacons follow.
#[derive(Clone, Debug)]
pub struct Beacons {
    pub list: Vec<Beacon>,
    pub nests: Vec<BeaconId>,
    pub foods: Vec<BeaconId>,
    /// Stack of beacons in the nest's dispenser; robots take from the top.
    pub dispenser: Vec<BeaconId>,
    /// Regular beacons lying in the field (landmarks are checked directly).
    pub grid: Grid,
    /// Where beacon memory lives when not in `list` (hardware in the loop).
    pub remote: Option<Arc<dyn RemoteBeacons>>,
}

impl Beacons {
    /// The beacon with id `id`.
    pub fn get(&self, id: BeaconId) -> &Beacon {
        &self.list[id.0 as usize]
    }

    /// The ids of the nests and the foods (`landmark_list`'s).
    pub fn landmarks(&self) -> impl Iterator<Item = BeaconId> {
        (0..self.landmark_count() as u32).map(BeaconId)
    }

    /// The nests and then the foods themselves: the first beacons.
    pub fn landmark_list(&self) -> &[Beacon] {
        debug_assert!(self.nests.iter().chain(&self.foods).enumerate().all(|(k, id)| id.0 as usize == k), "landmarks come first, nests then foods");
        &self.list[..self.landmark_count()]
    }

    fn landmark_count(&self) -> usize {
        self.nests.len() + self.foods.len()
    }

    /// The nest nearest `point` (D55: robots start, and dispensed beacons wait, at the first).
    pub fn nearest_nest(&self, point: Vec2) -> BeaconId {
        let distance = |id: &BeaconId| self.get(*id).position.distance(point);
        *self.nests.iter().min_by(|a, b| distance(a).total_cmp(&distance(b))).expect("a scenario has a nest")
    }

    /// The beacon's memory, wherever it lives.
    pub fn memory(&self, id: BeaconId) -> BeaconMemory {
        match &self.remote {
            Some(remote) => remote.memory(id),
            None => self.get(id).memory.clone(),
        }
    }

    /// The beacon's status, wherever its memory lives.
    pub fn status(&self, id: BeaconId) -> Status {
        match &self.remote {
            Some(remote) => remote.memory(id).status(),
            None => self.get(id).memory.status(),
        }
    }

    fn get_mut(&mut self, id: BeaconId) -> &mut Beacon {
        &mut self.list[id.0 as usize]
    }

    /// Mote-to-mote exchange: the beacon takes a neighbour's `offer`
    /// ([`BeaconMemory::take_offer`]), wherever its memory lives; true if its own changed.
    pub fn take_offer(&mut self, id: BeaconId, now: Tick, offer: Pheromones, config: &BeaconConfig) -> bool {
        match &self.remote {
            Some(remote) => remote.offer(id, offer),
            None => self.get_mut(id).memory.take_offer(now, offer, config),
        }
    }

    /// Put a regular beacon down in the field at `position`.
    pub fn place_in_field(&mut self, id: BeaconId, position: Vec2) {
        let beacon = self.get_mut(id);
        beacon.position = position;
        beacon.place = Place::Field;
        self.grid.insert(id.0, position);
    }

    /// Take a regular beacon out of the field (to a gripper, or gone).
    pub fn take_from_field(&mut self, id: BeaconId, to: Place) {
        self.grid.remove(id.0);
        self.get_mut(id).place = to;
    }
}

/// Every robot of the run; ids index it and stay valid for the whole run (robots in the
/// nest, not yet released, are in it too).
#[derive(Clone, Debug, Default)]
pub struct Robots(Vec<Robot>);

impl Robots {
    /// How many robots the run has.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Whether the run has no robot (never, once set up).
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Every robot's id, in id order: the order of every stage.
    pub fn ids(&self) -> impl Iterator<Item = RobotId> + use<> {
        (0..self.0.len() as u32).map(RobotId)
    }

    /// The robots, in id order.
    pub fn iter(&self) -> impl Iterator<Item = &Robot> {
        self.0.iter()
    }
}

impl core::ops::Index<RobotId> for Robots {
    type Output = Robot;
    fn index(&self, id: RobotId) -> &Robot {
        &self.0[id.0 as usize]
    }
}

impl core::ops::IndexMut<RobotId> for Robots {
    fn index_mut(&mut self, id: RobotId) -> &mut Robot {
        &mut self.0[id.0 as usize]
    }
}

/// One robot's body.
#[derive(Clone, Debug)]
pub struct Robot {
    pub position: Vec2,
    /// The unit vector the robot faces.
    pub heading: Vec2,
    /// In the field yet (robots may be released one at a time).
    pub released: bool,
    /// The step from which the robot may enter the field.
    pub release_step: Tick,
    pub program: Program,
    pub beacons_carried: u32,
    pub food: bool,
    /// When the robot's current leg began: its release, its last delivery at the nest, or
    /// its last pellet picked up at the food.
    pub leg_started: Tick,
    /// The controller's last report of itself.
    pub telemetry: Telemetry,
}

/// Everything fixed for a run: the scenario's own tables that the world reads, and the
/// few values derived from them.
#[derive(Clone, Debug)]
pub struct Constants {
    pub field: FieldSpec,
    pub robots: RobotSpec,
    pub beacons: BeaconSpec,
    pub probabilities: ProbabilitySpec,
    pub world: WorldSpec,
    pub exchange: ExchangeSpec,
    /// Equation 1's discount and the pheromone floor, for mote-to-mote exchange.
    pub controller: ControllerSpec,
    /// The beacons' decay and disuse, as beacon memory takes them.
    pub beacon: BeaconConfig,
    /// Steps between a travel's sight checks: `world.sight_check_interval`, at least 1.
    pub sight_check_interval: u64,
    /// Steps of a full-turn survey (D3).
    pub look_steps: u32,
    /// One step's turn at rotation speed, and one step of a survey's turn (cos, sin).
    pub rotation_turn: Vec2,
    pub look_turn: Vec2,
}

/// What went over the beacons' radio: the cost of the paper's method, and of mote-to-mote
/// exchange beside it (D56).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Radio {
    /// Robots' calls to beacons (read, write, touch, lock, unlock, status): each a request
    /// and its answer.
    pub robot_exchanges: u64,
    /// Motes' broadcasts to the motes in range.
    pub mote_broadcasts: u64,
    /// Broadcasts heard that changed the hearer's pheromones.
    pub exchange_updates: u64,
}

/// A scenario the world cannot be built from, although it passed validation.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct SetupError(pub String);

/// The state of the simulated world.
#[derive(Clone, Debug)]
pub struct World {
    /// Steps done so far; also every beacon's clock.
    pub step: Tick,
    pub constants: Constants,
    /// Walls inside the field (none in the paper's).
    pub walls: Walls,
    pub robots: Robots,
    pub beacons: Beacons,
    /// Robots in the field, by position.
    pub robot_grid: Grid,
    /// Where robots enter the field, nearest the nest first (D29).
    pub start_places: Vec<Vec2>,
    /// The world's own random stream (stream 0 of the run seed).
    pub rng: ChaCha8Rng,
    pub pellets_delivered: u64,
    /// What went over the beacons' radio so far.
    pub radio: Radio,
    /// Where the robots' time went so far, summed over robots.
    pub time_use: TimeUse,
    /// Reused buffer of beacon ids for surveys and the beacons' exchange. The one piece of
    /// scratch in the state (not in a pipeline beside it, as rapier keeps its own): stages
    /// are functions of the world, and each use clears it first, so what it holds between
    /// steps is never read.
    pub(crate) scratch: Vec<BeaconId>,
}

impl World {
    /// The world at step 0 of `scenario` with `seed`.
    pub fn new(scenario: &Scenario, seed: u64) -> Result<World, SetupError> {
        let constants = constants_of(scenario);
        let (width, height) = (constants.field.width, constants.field.height);
        let landmarks = scenario.nests.0.len() + scenario.foods.0.len();
        let mut beacons = Beacons {
            list: Vec::with_capacity(landmarks + scenario.beacons.total as usize),
            nests: Vec::new(),
            foods: Vec::new(),
            dispenser: Vec::new(),
            // A survey asks for beacons within range: cells of one range make it 3 x 3 cells.
            grid: Grid::new(width, height, constants.beacons.range),
            remote: None,
        };
        if scenario.nests.0.is_empty() || scenario.foods.0.is_empty() {
            return Err(SetupError("a scenario needs a nest and a food source".into()));
        }
        for event in &scenario.events {
            if let crate::scenario::EventSpec::FoodMove { food, x, y, .. } = *event {
                let inside = (0.0..=scenario.field.width).contains(&x) && (0.0..=scenario.field.height).contains(&y);
                if food as usize >= scenario.foods.0.len() || !inside {
                    return Err(SetupError(format!("events: food_move of food {food} to ({x}, {y}): no such food source, or outside the field")));
                }
            }
        }
        let kinds = scenario.nests.iter().map(|spec| (BeaconKind::Nest, spec));
        for (kind, spec) in kinds.chain(scenario.foods.iter().map(|spec| (BeaconKind::Food, spec))) {
            let id = BeaconId(beacons.list.len() as u32);
            match kind {
                BeaconKind::Nest => beacons.nests.push(id),
                _ => beacons.foods.push(id),
            }
            let pheromones = Pheromones { foraging: spec.foraging, ferrying: spec.ferrying, wandering: 0.0 };
            beacons.list.push(Beacon {
                kind,
                position: Vec2::new(spec.x, spec.y),
                radius: spec.radius,
                place: Place::Field,
                broadcasts: 0,
                memory: BeaconMemory::new(Status::Deployed, pheromones, 0),
            });
        }
        if scenario.beacons.placed.len() > scenario.beacons.total as usize {
            return Err(SetupError(format!(
                "beacons.total = {}: fewer than the {} beacons placed",
                scenario.beacons.total,
                scenario.beacons.placed.len()
            )));
        }
        for index in 0..scenario.beacons.total as usize {
            let id = BeaconId(beacons.list.len() as u32);
            let (memory, position) = match scenario.beacons.placed.get(index) {
                Some(placed) => {
                    let status = match placed.status {
                        PlacedStatus::Deployed => Status::Deployed,
                        PlacedStatus::Inactive => Status::Inactive,
                    };
                    let pheromones = Pheromones { foraging: placed.foraging, ferrying: placed.ferrying, wandering: 0.0 };
                    (BeaconMemory::new(status, pheromones, 0), Some(Vec2::new(placed.x, placed.y)))
                }
                None => (BeaconMemory::new(Status::Inactive, Pheromones::default(), 0), None),
            };
            let nest = beacons.get(beacons.nests[0]).position;
            beacons.list.push(Beacon {
                kind: BeaconKind::Regular,
                position: nest,
                radius: 0.0,
                place: Place::Dispenser,
                broadcasts: 0,
                memory,
            });
            match position {
                Some(position) => beacons.place_in_field(id, position),
                None => beacons.dispenser.push(id),
            }
        }
        // Dispense in id order: the lowest id comes off the top first.
        beacons.dispenser.reverse();

        let walls = Walls::of(&scenario.field);
        let start_places = start_places(scenario, &constants, &walls);
        let count = scenario.robots.count as usize;
        let room = start_places.len();
        if room == 0 || (scenario.robots.release == Release::Together && room < count) {
            let r = constants.robots.radius;
            return Err(SetupError(format!(
                "robots.count = {count}: robots of radius {r} released together do not fit in the field at once (room for {room})"
            )));
        }
        let release_interval = match scenario.robots.release {
            Release::Together => 0,
            // D37: each robot when the previous one is half-way through its first survey.
            Release::Staggered => u64::from(constants.look_steps).div_ceil(2),
        };
        let nest = beacons.get(beacons.nests[0]).position;
        let robots = Robots((0..count)
            .map(|i| Robot {
                position: nest,
                heading: Vec2::new(1.0, 0.0),
                released: false,
                release_step: i as u64 * release_interval,
                program: Program::Idle,
                beacons_carried: 0,
                food: false,
                leg_started: 0,
                telemetry: Telemetry::START,
            })
            .collect());
        // Cells fit the most frequent query, a move's collision sweep (two radii plus a
        // step): its box is two cells wide, so it touches 3 x 3 cells. Other cells would
        // visit robots in another order, which the sweeps' exact ties depend on (the
        // fingerprints would move). Occlusion queries, ten times rarer, touch up to 6 x 6.
        let reach = 2.0 * constants.robots.radius + constants.robots.forward_speed;
        Ok(World {
            step: 0,
            robot_grid: Grid::new(width, height, reach),
            constants,
            walls,
            robots,
            beacons,
            start_places,
            rng: rng_stream(seed, 0),
            pellets_delivered: 0,
            radio: Radio::default(),
            time_use: TimeUse::default(),
            scratch: Vec::new(),
        })
    }

    /// Rand(p) on the world's stream.
    pub fn rand(&mut self, p: f64) -> bool {
        // Skipping the draw at p = 0 keeps runs with a feature off cheap; it is still a
        // pure function of the scenario.
        p > 0.0 && rand_with(&mut self.rng, p)
    }

    /// Distance from a robot to a beacon's edge.
    pub fn gap_to(&self, robot: RobotId, beacon: BeaconId) -> f64 {
        let b = self.beacons.get(beacon);
        self.robots[robot].position.distance(b.position) - b.radius
    }

    /// Is the robot within interaction distance of the beacon (D20)?
    pub fn within_reach(&self, robot: RobotId, beacon: BeaconId) -> bool {
        // Slack for rounding: a robot stopped by a landmark touches it from SKIN away.
        self.gap_to(robot, beacon) <= self.constants.beacons.interaction_distance + 1e-6
    }

    /// Is the robot within interaction distance of one of `landmarks` (a nest, a food)?
    pub fn within_reach_of_any(&self, robot: RobotId, landmarks: &[BeaconId]) -> bool {
        landmarks.iter().any(|&landmark| self.within_reach(robot, landmark))
    }

    /// Has a GoTo to `beacon` arrived (D28)? A landmark is reached within interaction
    /// distance of its edge (D20). A regular beacon is a point robots drive over: reached
    /// on it, or within interaction distance when something (a robot, a wall, a landmark)
    /// stops the approach. Surveys see from where the robot stands, so stopping short
    /// would shrink the graph's range.
    // Inlined: every travel step asks, and the call cost 1.3% of a run's instructions
    // (benches/RESULTS.md).
    #[inline(always)]
    pub fn arrived_at(&self, robot: RobotId, beacon: BeaconId, stopped: bool) -> bool {
        if self.beacons.get(beacon).kind != BeaconKind::Regular || !self.constants.world.arrive_on_beacon {
            return self.within_reach(robot, beacon);
        }
        self.gap_to(robot, beacon) <= 1e-6 || (stopped && self.within_reach(robot, beacon))
    }

    /// Answer a controller's request: at once, or by starting a motor program.
    pub fn handle(&mut self, robot: RobotId, request: Request) -> Answer {
        self.radio.robot_exchanges += u64::from(request.is_radio());
        let reply = match request {
            Request::Look => return Answer::Started(Program::Look { steps_left: self.constants.look_steps }),
            Request::TravelTo(beacon) => {
                if self.arrived_at(robot, beacon, false) {
                    Reply::Travel(Travel::Arrived)
                } else {
                    return Answer::Started(Program::Travel(TravelState::new(beacon, self.constants.sight_check_interval)));
                }
            }
            Request::WalkTo(offset) => {
                if offset.length() == 0.0 {
                    Reply::Walk(Walk::Arrived)
                } else {
                    let r = &self.robots[robot];
                    let target = r.position + r.heading * offset.x + r.heading.perpendicular() * offset.y;
                    return Answer::Started(Program::Walk { target, route: Route::default(), steps: 0 });
                }
            }
            Request::SpiralSearch(ignore) => return Answer::Started(Program::Spiral(SpiralState::new(ignore))),
            Request::PickUp(beacon) => {
                let b = self.beacons.get(beacon);
                let can = b.kind == BeaconKind::Regular
                    && b.place == Place::Field
                    && self.within_reach(robot, beacon)
                    && self.robots[robot].beacons_carried < self.constants.robots.max_beacons_held;
                if can {
                    self.beacons.take_from_field(beacon, Place::Carried(robot));
                    self.robots[robot].beacons_carried += 1;
                }
                Reply::Flag(can)
            }
            Request::PutDown(beacon) => {
                if self.beacons.get(beacon).place == Place::Carried(robot) {
                    self.beacons.place_in_field(beacon, self.robots[robot].position);
                    self.robots[robot].beacons_carried -= 1;
                }
                Reply::Done
            }
            Request::TakeFromDispenser => {
                let can = self.within_reach_of_any(robot, &self.beacons.nests)
                    && self.robots[robot].beacons_carried < self.constants.robots.max_beacons_held;
                let taken = if can { self.beacons.dispenser.pop() } else { None };
                if let Some(beacon) = taken {
                    self.beacons.get_mut(beacon).place = Place::Carried(robot);
                    self.robots[robot].beacons_carried += 1;
                }
                Reply::Beacon(taken)
            }
            Request::DispenserHasBeacons => {
                Reply::Flag(self.within_reach_of_any(robot, &self.beacons.nests) && !self.beacons.dispenser.is_empty())
            }
            Request::ReturnToDispenser(beacon) => {
                if self.beacons.get(beacon).place == Place::Carried(robot) {
                    let now = self.step;
                    let beacons = &mut self.beacons;
                    beacons.list[beacon.0 as usize].place = Place::Dispenser;
                    match &beacons.remote {
                        Some(remote) => remote.retire(beacon, now),
                        None => beacons.list[beacon.0 as usize].memory.set_status(Status::Inactive, now),
                    }
                    self.beacons.dispenser.push(beacon);
                    self.robots[robot].beacons_carried -= 1;
                }
                Reply::Done
            }
            // D39: one pellet per trip; picking up again while carrying one changes nothing.
            Request::PickUpFood => {
                if !self.robots[robot].food && self.within_reach_of_any(robot, &self.beacons.foods) {
                    let r = &mut self.robots[robot];
                    r.food = true;
                    self.time_use.pellets_picked_up += 1;
                    self.time_use.trip_steps_to_food += self.step - r.leg_started;
                    r.leg_started = self.step;
                }
                Reply::Done
            }
            Request::DropFood => {
                let delivered = self.robots[robot].food && self.within_reach_of_any(robot, &self.beacons.nests);
                if delivered {
                    let r = &mut self.robots[robot];
                    r.food = false;
                    self.pellets_delivered += 1;
                    self.time_use.trip_steps_to_nest += self.step - r.leg_started;
                    r.leg_started = self.step;
                }
                Reply::Flag(delivered)
            }
            Request::Read(beacon) => {
                debug_assert!(self.beacons.remote.is_none(), "a simulated radio read while the memory is remote");
                // P_unreliable: the beacon does not answer. Only reads are unreliable here,
                // so an update fails exactly when its read of c does (D27).
                let unreliable = self.constants.probabilities.p_unreliable;
                if self.beacons.get(beacon).place == Place::Removed || self.rand(unreliable) {
                    Reply::Reading(Err(forage_core::LinkError::NoReply))
                } else {
                    Reply::Reading(Ok(self.beacons.get(beacon).memory.read(self.step, &self.constants.beacon)))
                }
            }
            Request::WritePheromones { beacon, pheromones, expected_version } => {
                let now = self.step;
                Reply::Link(self.with_mote(beacon, |m| m.write_pheromones(now, pheromones, expected_version)).and_then(|r| r))
            }
            Request::Touch(beacon) => {
                let now = self.step;
                Reply::Link(self.with_mote(beacon, |m| m.touch(now)))
            }
            Request::Lock(beacon) => Reply::Lock(self.with_mote(beacon, |m| m.try_lock(robot))),
            Request::Unlock(beacon) => Reply::Link(self.with_mote(beacon, |m| m.unlock(robot))),
            Request::SetStatus(beacon, status) => {
                let now = self.step;
                Reply::Link(self.with_mote(beacon, |m| m.set_status(status, now)))
            }
        };
        Answer::Reply(reply)
    }

    /// Apply `operation` to a beacon's memory, unless the beacon is gone for good.
    fn with_mote<T>(
        &mut self,
        beacon: BeaconId,
        operation: impl FnOnce(&mut BeaconMemory) -> T,
    ) -> Result<T, forage_core::LinkError> {
        // With the beacons on the network the robots' own links reach them, not this one.
        debug_assert!(self.beacons.remote.is_none(), "a simulated radio message while the memory is remote");
        let b = self.beacons.get_mut(beacon);
        if b.place == Place::Removed {
            Err(forage_core::LinkError::NoReply)
        } else {
            Ok(operation(&mut b.memory))
        }
    }
}

/// How the world takes a request.
#[derive(Clone, Debug, PartialEq)]
pub enum Answer {
    /// Answered now; the controller goes on in this step.
    Reply(Reply),
    /// A motor program started; the controller waits until it ends.
    Started(Program),
}

pub(crate) fn constants_of(scenario: &Scenario) -> Constants {
    let robots = &scenario.robots;
    let look_steps = (core::f64::consts::TAU / robots.rotation_speed).ceil().max(1.0) as u32;
    Constants {
        field: scenario.field.clone(),
        robots: robots.clone(),
        beacons: scenario.beacons.clone(),
        probabilities: scenario.probabilities.clone(),
        world: scenario.world,
        exchange: scenario.exchange,
        controller: scenario.controller.clone(),
        beacon: BeaconConfig { decay: scenario.beacons.decay, disuse_period: scenario.beacons.disuse_period },
        sight_check_interval: scenario.world.sight_check_interval.max(1),
        look_steps,
        rotation_turn: Vec2::from_angle(robots.rotation_speed.min(core::f64::consts::PI)),
        look_turn: Vec2::from_angle(core::f64::consts::TAU / f64::from(look_steps)),
    }
}

/// D29: robots enter the field around the nest on a hexagonal lattice, `start_spacing`
/// diameters apart (2 by default: room to turn and pass), at the nearest free place, inside
/// the field and clear of the landmarks and the walls. Enough places for four swarms are
/// kept. D55: with several nests, each has its lattice and the places take turns, nest by
/// nest; where two lattices overlap, release finds the place taken and goes on to the next.
fn start_places(scenario: &Scenario, constants: &Constants, walls: &Walls) -> Vec<Vec2> {
    let wanted = 4 * (scenario.robots.count as usize).max(16);
    let around: Vec<Vec<Vec2>> = scenario
        .nests
        .iter()
        .map(|nest| places_around(Vec2::new(nest.x, nest.y), wanted.div_ceil(scenario.nests.0.len()), scenario, constants, walls))
        .collect();
    let longest = around.iter().map(Vec::len).max().unwrap_or(0);
    (0..longest).flat_map(|k| around.iter().filter_map(move |places| places.get(k).copied())).take(wanted).collect()
}

/// The `wanted` places of D29's lattice nearest `nest`.
fn places_around(nest: Vec2, wanted: usize, scenario: &Scenario, constants: &Constants, walls: &Walls) -> Vec<Vec2> {
    let spacing = 2.0 * constants.robots.radius * scenario.robots.start_spacing;
    let reach = libm::hypot(constants.field.width, constants.field.height);
    // The nearest `wanted` places lie within the smallest radius that holds that many:
    // start from the radius of a disk of them and double it until it does (or covers the
    // field), rather than lay the lattice over the whole field.
    let mut radius = (wanted as f64 * spacing * spacing * 3f64.sqrt() / 2.0 / core::f64::consts::PI).sqrt().min(reach);
    let mut places = lattice_places(nest, scenario, constants, walls, radius);
    while places.len() < wanted && radius < reach {
        radius = (2.0 * radius).min(reach);
        places = lattice_places(nest, scenario, constants, walls, radius);
    }
    places.truncate(wanted);
    places
}

/// The places of D29's lattice within `radius` of `nest` (all of them from the field's
/// diagonal on), nearest first: by distance, then lattice row and column, which count from
/// the nest and so do not depend on the radius.
fn lattice_places(nest: Vec2, scenario: &Scenario, constants: &Constants, walls: &Walls, radius: f64) -> Vec<Vec2> {
    let r = constants.robots.radius;
    let spacing = 2.0 * r * scenario.robots.start_spacing;
    let landmarks: Vec<(Vec2, f64)> =
        scenario.nests.iter().chain(scenario.foods.iter()).map(|l| (Vec2::new(l.x, l.y), l.radius)).collect();
    let row_height = spacing * 3f64.sqrt() / 2.0;
    let reach = libm::hypot(constants.field.width, constants.field.height);
    let (radius, everywhere) = (radius.min(reach), radius >= reach);
    let (columns, rows) = ((radius / spacing).ceil() as i64, (radius / row_height).ceil() as i64);
    let mut candidates = Vec::new();
    for row in -rows..=rows {
        let shift = if row.rem_euclid(2) == 1 { spacing / 2.0 } else { 0.0 };
        for column in -columns..=columns {
            let at = nest + Vec2::new(column as f64 * spacing + shift, row as f64 * row_height);
            let inside = at.x >= r && at.x <= constants.field.width - r && at.y >= r && at.y <= constants.field.height - r;
            let clear = landmarks.iter().all(|&(center, radius)| at.distance(center) >= radius + r * 1.05);
            let distance = at.distance(nest);
            if inside && clear && (everywhere || distance <= radius) && walls.clear(at, r * 1.05) {
                candidates.push((distance, row, column, at));
            }
        }
    }
    candidates.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    candidates.into_iter().map(|(.., at)| at).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::{defaults, validation};

    /// The start places found by growing a disk around the nest are the nearest places of
    /// the whole lattice, in the same order: for a nest in a corner, in the middle, and for
    /// a swarm that needs nearly the whole field.
    #[test]
    fn start_places_are_the_nearest_of_the_whole_lattice() {
        let mut middle = defaults();
        (middle.nests.0[0].x, middle.nests.0[0].y) = (50.0, 50.0);
        let mut crowded = defaults();
        crowded.robots.count = 500;
        let mut tall = validation();
        tall.robots.count = 128;
        for scenario in [defaults(), middle, crowded, tall] {
            let constants = constants_of(&scenario);
            // D29 as first written: the lattice over the whole field, sorted.
            let walls = Walls::of(&scenario.field);
            let nest = scenario.nests.first();
            let mut everywhere = lattice_places(Vec2::new(nest.x, nest.y), &scenario, &constants, &walls, f64::INFINITY);
            everywhere.truncate(4 * (scenario.robots.count as usize).max(16));
            assert_eq!(start_places(&scenario, &constants, &walls), everywhere);
        }
    }

    /// D55: with two nests, the start places take turns, each the next nearest its nest.
    #[test]
    fn start_places_take_turns_between_the_nests() {
        let mut two = defaults();
        let second = crate::scenario::LandmarkSpec { x: 90.0, y: 10.0, ..two.nests.first().clone() };
        two.nests.0.push(second);
        two.robots.count = 40;
        let constants = constants_of(&two);
        let walls = Walls::of(&two.field);
        let places = start_places(&two, &constants, &walls);
        assert_eq!(places.len(), 4 * 40);
        let nearer_first = |place: &&Vec2| place.distance(Vec2::new(10.0, 10.0)) < place.distance(Vec2::new(90.0, 10.0));
        let first: Vec<&Vec2> = places.iter().step_by(2).collect();
        let second: Vec<&Vec2> = places.iter().skip(1).step_by(2).collect();
        assert!(first.iter().all(nearer_first) && !second.iter().any(nearer_first));
        // Around the first nest, the places one nest alone would have, in its order.
        let mut one = defaults();
        one.robots.count = 20;
        let alone = start_places(&one, &constants_of(&one), &walls);
        assert_eq!(first.into_iter().copied().collect::<Vec<_>>(), alone);
    }
}
