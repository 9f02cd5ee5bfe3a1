//! Unit tests of the controller against a small fake body and beacon link whose motor
//! programs finish at once. Each `can_*` condition has a case where only it fails.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::future::Future;
use std::pin::pin;
use std::rc::Rc;
use std::task::{Context, Poll, Waker};

use crate::*;

const NOW: Tick = 100;
const CONFIG: BeaconConfig = BeaconConfig { decay: 1.0, disuse_period: 270 };
const NEST: BeaconId = BeaconId(0);
const FOOD: BeaconId = BeaconId(1);
const C: BeaconId = BeaconId(10);
const P: BeaconId = BeaconId(11);
const N: BeaconId = BeaconId(12);

/// Beacon memory shared by every fake link of a test (one "radio world").
#[derive(Default)]
struct Motes {
    memory: BTreeMap<BeaconId, BeaconMemory>,
    silent: Vec<BeaconId>,
}

type Shared<T> = Rc<RefCell<T>>;

struct FakeLink {
    robot: RobotId,
    motes: Shared<Motes>,
}

impl FakeLink {
    fn with<T>(&self, beacon: BeaconId, f: impl FnOnce(&mut BeaconMemory) -> T) -> Result<T, LinkError> {
        let mut motes = self.motes.borrow_mut();
        if motes.silent.contains(&beacon) {
            return Err(LinkError::NoReply);
        }
        motes.memory.get_mut(&beacon).map(f).ok_or(LinkError::NoReply)
    }
}

impl BeaconLink for FakeLink {
    async fn read(&mut self, beacon: BeaconId) -> Result<BeaconReading, LinkError> {
        self.with(beacon, |m| m.read(NOW, &CONFIG))
    }
    async fn write_pheromones(&mut self, beacon: BeaconId, pheromones: Pheromones, version: u64) -> Result<(), LinkError> {
        self.with(beacon, |m| m.write_pheromones(NOW, pheromones, version))?
    }
    async fn touch(&mut self, beacon: BeaconId) -> Result<(), LinkError> {
        self.with(beacon, |m| m.touch(NOW))
    }
    async fn lock(&mut self, beacon: BeaconId) -> Result<bool, LinkError> {
        let robot = self.robot;
        self.with(beacon, |m| m.try_lock(robot))
    }
    async fn unlock(&mut self, beacon: BeaconId) -> Result<(), LinkError> {
        let robot = self.robot;
        self.with(beacon, |m| m.unlock(robot))
    }
    async fn set_status(&mut self, beacon: BeaconId, status: Status) -> Result<(), LinkError> {
        self.with(beacon, |m| m.set_status(status, NOW))
    }
}

/// A body that does what it is told at once and records what it was asked.
#[derive(Default)]
struct FakeBody {
    looks: Vec<Vec<Sighting>>,
    travel: Option<Travel>,
    walk: Option<Walk>,
    dispenser: Vec<BeaconId>,
    log: Vec<String>,
    delivered: u32,
    food: bool,
    reports: usize,
}

impl Body for FakeBody {
    async fn look(&mut self, seen: &mut Vec<Sighting>) {
        seen.clear();
        let next = if self.looks.len() > 1 { self.looks.remove(0) } else { self.looks.first().cloned().unwrap_or_default() };
        seen.extend(next);
        self.log.push("look".into());
    }
    async fn travel_to(&mut self, beacon: BeaconId) -> Travel {
        self.log.push(format!("travel {}", beacon.0));
        self.travel.unwrap_or(Travel::Arrived)
    }
    async fn walk_to(&mut self, offset: Vec2) -> Walk {
        self.log.push(format!("walk {:.1} {:.1}", offset.x, offset.y));
        self.walk.unwrap_or(Walk::Arrived)
    }
    async fn spiral_search(&mut self, ignore: Option<BeaconId>) -> bool {
        self.log.push(format!("spiral ignoring {:?}", ignore.map(|b| b.0)));
        true
    }
    async fn pick_up(&mut self, beacon: BeaconId) -> bool {
        self.log.push(format!("pick up {}", beacon.0));
        true
    }
    async fn put_down(&mut self, beacon: BeaconId) {
        self.log.push(format!("put down {}", beacon.0));
    }
    async fn take_from_dispenser(&mut self) -> Option<BeaconId> {
        self.dispenser.pop()
    }
    async fn dispenser_has_beacons(&mut self) -> bool {
        !self.dispenser.is_empty()
    }
    async fn return_to_dispenser(&mut self, beacon: BeaconId) {
        self.dispenser.push(beacon);
        self.log.push(format!("return {}", beacon.0));
    }
    async fn pick_up_food(&mut self) {
        self.food = true;
    }
    async fn drop_food(&mut self) -> bool {
        let had = self.food;
        self.delivered += u32::from(had);
        self.food = false;
        had
    }
    fn report(&mut self, _state: &RobotState) {
        self.reports += 1;
    }
}

type TestController = Controller<FakeBody, FakeLink>;

fn params() -> ControllerParams {
    ControllerParams {
        reward: 1.0,
        gamma: 0.9,
        epsilon: 1e-9,
        beacon_range: 15.0,
        max_beacons_held: 1,
        p_follow: 1.0,
        explore: ExploreParams { p_explore: 0.0, countdown: 1 },
        acquire: AcquireParams { p_acquire: 1.0, p_return: 1.0 },
        deploy: DeployParams { p_deploy: 1.0, fraction: 0.9, min_spacing: 0.1 },
        p_optimize: 1.0,
        p_remove: 1.0,
    }
}

fn controller_on(motes: &Shared<Motes>, id: u32) -> TestController {
    let link = FakeLink { robot: RobotId(id), motes: motes.clone() };
    Controller::new(RobotId(id), params(), rng_stream(7, u64::from(id)), FakeBody::default(), link)
}

fn controller() -> TestController {
    controller_on(&Rc::new(RefCell::new(Motes::default())), 1)
}

/// Run a future that must finish without waiting (the fakes never wait).
fn run<T>(future: impl Future<Output = T>) -> T {
    let mut future = pin!(future);
    match future.as_mut().poll(&mut Context::from_waker(Waker::noop())) {
        Poll::Ready(value) => value,
        Poll::Pending => panic!("a fake motor program was left waiting"),
    }
}

fn reading(foraging: f64, ferrying: f64) -> BeaconReading {
    BeaconReading {
        pheromones: Pheromones { foraging, ferrying, wandering: 0.0 },
        status: Status::Deployed,
        lock: None,
        disused: false,
        version: 0,
    }
}

fn neighbor(id: BeaconId, x: f64, y: f64, foraging: f64, ferrying: f64) -> Neighbor {
    Neighbor { id, kind: BeaconKind::Regular, offset: Vec2::new(x, y), reading: reading(foraging, ferrying) }
}

fn sighting(id: BeaconId, kind: BeaconKind, x: f64, y: f64) -> Sighting {
    Sighting { beacon: id, kind, offset: Vec2::new(x, y) }
}

fn place(motes: &Shared<Motes>, id: BeaconId, status: Status, foraging: f64, ferrying: f64) {
    let pheromones = Pheromones { foraging, ferrying, wandering: 0.0 };
    motes.borrow_mut().memory.insert(id, BeaconMemory::new(status, pheromones, NOW));
}

// ---- CanMoveBeacon -------------------------------------------------------------------

/// A straight-able path p -> c -> n on the FORAGING gradient where every condition holds.
fn movable() -> TestController {
    let mut ctl = controller();
    ctl.state.c = Some(C);
    ctl.state.p = Some(P);
    ctl.state.n = Some(N);
    ctl.survey.current = Some(reading(0.6, 0.6));
    ctl.survey.neighbors = vec![neighbor(P, -10.0, 0.0, 0.5, 0.5), neighbor(N, 10.0, 0.0, 0.7, 0.5)];
    ctl
}

#[test]
fn can_move_beacon_when_every_condition_holds() {
    let ctl = movable();
    assert_eq!(ctl.can_move_beacon(&ctl.survey.neighbors), Ok(()));
}

#[test]
fn can_move_beacon_fails_only_condition_1_when_the_gripper_is_full() {
    let mut ctl = movable();
    ctl.state.carrying.push(BeaconId(99));
    assert_eq!(ctl.can_move_beacon(&ctl.survey.neighbors), Err(Unmet(1)));
}

#[test]
fn can_move_beacon_fails_only_condition_2_when_the_path_is_not_monotone() {
    let mut ctl = movable();
    ctl.survey.neighbors[1].reading.pheromones.foraging = 0.55;
    assert_eq!(ctl.can_move_beacon(&ctl.survey.neighbors), Err(Unmet(2)));
}

#[test]
fn can_move_beacon_fails_only_condition_2_when_p_is_out_of_sight() {
    let mut ctl = movable();
    ctl.survey.neighbors.remove(0);
    assert_eq!(ctl.can_move_beacon(&ctl.survey.neighbors), Err(Unmet(2)));
}

#[test]
fn can_move_beacon_fails_only_condition_3_when_another_robot_holds_n() {
    let mut ctl = movable();
    ctl.survey.neighbors[1].reading.lock = Some(RobotId(9));
    assert_eq!(ctl.can_move_beacon(&ctl.survey.neighbors), Err(Unmet(3)));
}

#[test]
fn can_move_beacon_fails_only_condition_4_when_the_network_is_expanding_here() {
    let mut ctl = movable();
    ctl.survey.current = Some(reading(0.6, 0.0));
    assert_eq!(ctl.can_move_beacon(&ctl.survey.neighbors), Err(Unmet(4)));
}

#[test]
fn can_move_beacon_fails_only_condition_5_when_moving_c_breaks_another_path() {
    let mut ctl = movable();
    // y -> c -> n is monotone on FORAGING, and y is out of range of n (17.2 > 15).
    ctl.survey.neighbors.push(neighbor(BeaconId(13), 0.0, 14.0, 0.4, 0.5));
    assert_eq!(ctl.can_move_beacon(&ctl.survey.neighbors), Err(Unmet(5)));
}

#[test]
fn can_move_beacon_allows_another_path_whose_ends_reach_each_other() {
    let mut ctl = movable();
    ctl.survey.neighbors.push(neighbor(BeaconId(13), 5.0, 8.0, 0.4, 0.5));
    assert_eq!(ctl.can_move_beacon(&ctl.survey.neighbors), Ok(()));
}

#[test]
fn can_move_beacon_never_moves_the_nest_or_the_food() {
    let mut ctl = movable();
    ctl.body.looks = vec![vec![sighting(C, BeaconKind::Food, 1.0, 0.0)]];
    ctl.state.c = None;
    run(ctl.survey_surroundings()); // learns that C is the food
    ctl.state.c = Some(C);
    ctl.survey.current = Some(reading(0.6, 0.6));
    ctl.survey.neighbors = movable().survey.neighbors;
    assert_eq!(ctl.can_move_beacon(&ctl.survey.neighbors), Err(Unmet(0)));
    assert_eq!(ctl.can_remove_beacon(&ctl.survey.neighbors), Err(Unmet(0)));
}

// ---- CanRemoveBeacon -----------------------------------------------------------------

/// c is redundant: b (= n) is higher in both gradients and reaches every other neighbor.
fn removable() -> TestController {
    let mut ctl = controller();
    ctl.state.c = Some(C);
    ctl.state.p = Some(P);
    ctl.state.n = Some(N);
    ctl.survey.current = Some(reading(0.5, 0.5));
    ctl.survey.neighbors = vec![neighbor(N, 5.0, 0.0, 0.6, 0.6), neighbor(P, 5.0, 5.0, 0.4, 0.4)];
    ctl
}

#[test]
fn can_remove_beacon_when_every_condition_holds() {
    let ctl = removable();
    assert_eq!(ctl.can_remove_beacon(&ctl.survey.neighbors), Ok(()));
}

#[test]
fn can_remove_beacon_fails_only_condition_1_when_c_is_locked() {
    let mut ctl = removable();
    ctl.survey.current.as_mut().unwrap().lock = Some(RobotId(5));
    assert_eq!(ctl.can_remove_beacon(&ctl.survey.neighbors), Err(Unmet(1)));
}

#[test]
fn can_remove_beacon_fails_only_condition_1_when_p_is_locked() {
    let mut ctl = removable();
    ctl.survey.neighbors[1].reading.lock = Some(RobotId(5));
    assert_eq!(ctl.can_remove_beacon(&ctl.survey.neighbors), Err(Unmet(1)));
}

#[test]
fn can_remove_beacon_fails_only_condition_2_when_one_gradient_is_zero() {
    let mut ctl = removable();
    ctl.survey.current = Some(reading(0.5, 0.0));
    assert_eq!(ctl.can_remove_beacon(&ctl.survey.neighbors), Err(Unmet(2)));
}

#[test]
fn can_remove_beacon_fails_only_condition_3_when_a_used_path_may_be_occluded() {
    let mut ctl = removable();
    ctl.state.p = None;
    ctl.state.n = None;
    ctl.survey.neighbors.truncate(1);
    assert_eq!(ctl.can_remove_beacon(&ctl.survey.neighbors), Err(Unmet(3)));
}

#[test]
fn can_remove_beacon_fails_only_condition_4_when_p_and_n_do_not_reach_each_other() {
    let mut ctl = removable();
    // p and n 16 apart; the redundant b between them reaches both.
    ctl.survey.neighbors = vec![
        neighbor(P, -8.0, 0.0, 0.4, 0.4),
        neighbor(N, 8.0, 0.0, 0.45, 0.45),
        neighbor(BeaconId(13), 0.0, 3.0, 0.6, 0.6),
    ];
    assert_eq!(ctl.can_remove_beacon(&ctl.survey.neighbors), Err(Unmet(4)));
}

#[test]
fn can_remove_beacon_fails_only_condition_5_when_c_is_needed() {
    let mut ctl = removable();
    ctl.survey.neighbors[0].reading.pheromones.ferrying = 0.4;
    assert_eq!(ctl.can_remove_beacon(&ctl.survey.neighbors), Err(Unmet(5)));
}

#[test]
fn can_remove_beacon_on_an_island_without_gradient() {
    let mut ctl = removable();
    ctl.survey.current = Some(reading(0.0, 0.0));
    ctl.survey.neighbors[0].reading.pheromones = Pheromones::default();
    assert_eq!(ctl.can_remove_beacon(&ctl.survey.neighbors), Ok(()));
}

#[test]
fn can_remove_beacon_when_alone_and_disused() {
    let mut ctl = removable();
    ctl.state.p = None;
    ctl.state.n = None;
    ctl.survey.neighbors.clear();
    let mut here = reading(0.5, 0.5);
    here.disused = true;
    ctl.survey.current = Some(here);
    assert_eq!(ctl.can_remove_beacon(&ctl.survey.neighbors), Ok(()));
}

// ---- CanDeploy -----------------------------------------------------------------------

fn deployable() -> TestController {
    let mut ctl = controller();
    ctl.state.carrying.push(BeaconId(20));
    ctl.survey.neighbors = vec![neighbor(P, 10.0, 0.0, 0.0, 0.0), neighbor(N, 0.0, 10.0, 0.0, 0.0)];
    ctl
}

fn ring(count: usize) -> Vec<Neighbor> {
    (0..count)
        .map(|i| {
            let at = Vec2::from_angle(i as f64 * core::f64::consts::TAU / count as f64) * 10.0;
            neighbor(BeaconId(30 + i as u32), at.x, at.y, 0.0, 0.0)
        })
        .collect()
}

#[test]
fn can_deploy_when_every_condition_holds() {
    let ctl = deployable();
    assert_eq!(ctl.can_deploy(&ctl.survey.neighbors), Ok(()));
}

#[test]
fn can_deploy_fails_only_condition_1_after_a_failed_deployment() {
    let mut ctl = deployable();
    ctl.state.deploy_failed = true;
    assert_eq!(ctl.can_deploy(&ctl.survey.neighbors), Err(Unmet(1)));
    assert_eq!(ctl.can_deploy(&[]), Ok(()), "with nothing in sight a failed deployment does not matter");
}

#[test]
fn can_deploy_fails_only_condition_2_without_a_beacon() {
    let mut ctl = deployable();
    ctl.state.carrying.clear();
    assert_eq!(ctl.can_deploy(&ctl.survey.neighbors), Err(Unmet(2)));
}

#[test]
fn can_deploy_fails_only_condition_3_when_neighbors_surround_the_robot() {
    let ctl = deployable();
    assert_eq!(ctl.can_deploy(&ring(5)), Err(Unmet(3)));
    let mut gappy = ring(8);
    gappy.retain(|b| b.offset.y >= -1e-9); // five neighbors on one half: a 180 degree gap
    assert_eq!(ctl.can_deploy(&gappy), Ok(()));
}

// ---- Gradients -----------------------------------------------------------------------

#[test]
fn next_beacon_returns_none_on_equal_values() {
    let mut ctl = controller();
    ctl.survey.current = Some(reading(0.5, 0.0));
    let neighbors = [neighbor(N, 1.0, 0.0, 0.5, 0.0)];
    assert_eq!(ctl.next_beacon(&neighbors, Mode::Foraging), None);
}

#[test]
fn next_beacon_follows_the_mode_gradient_upwards() {
    let mut ctl = controller();
    ctl.survey.current = Some(reading(0.5, 0.5));
    let neighbors = [neighbor(P, 1.0, 0.0, 0.9, 0.1), neighbor(N, -1.0, 0.0, 0.6, 0.8)];
    assert_eq!(ctl.next_beacon(&neighbors, Mode::Foraging), Some(P));
    assert_eq!(ctl.next_beacon(&neighbors, Mode::Ferrying), Some(N));
    assert_eq!(ctl.next_beacon(&[], Mode::Ferrying), None);
}

#[test]
fn next_wander_beacon_picks_the_least_visited() {
    let ctl = controller();
    let mut neighbors = [neighbor(P, 1.0, 0.0, 0.0, 0.0), neighbor(N, -1.0, 0.0, 0.0, 0.0)];
    neighbors[0].reading.pheromones.wandering = -3.0;
    neighbors[1].reading.pheromones.wandering = -1.0;
    assert_eq!(ctl.next_wander_beacon(&neighbors), Some(N));
    assert_eq!(ctl.next_wander_beacon(&[]), None);
}

fn at_beacon_c(ctl: &mut TestController, motes: &Shared<Motes>, foraging: f64, ferrying: f64) {
    place(motes, C, Status::Deployed, foraging, ferrying);
    ctl.state.c = Some(C);
    ctl.survey.current = Some(motes.borrow().memory[&C].read(NOW, &CONFIG));
}

#[test]
fn update_pheromones_applies_equation_1_and_consumes_the_reward_once() {
    let motes = Rc::new(RefCell::new(Motes::default()));
    let mut ctl = controller_on(&motes, 1);
    at_beacon_c(&mut ctl, &motes, 0.1, 0.0);
    ctl.survey.neighbors = vec![neighbor(N, 5.0, 0.0, 0.5, 0.2)];
    ctl.state.r_ferrying = 1.0;
    run(ctl.update_pheromones());
    let written = motes.borrow().memory[&C].read(NOW, &CONFIG).pheromones;
    let expected = Pheromones { foraging: 0.9 * 0.5, ferrying: 1.0 + 0.9 * 0.2, wandering: -1.0 };
    assert_eq!(written, expected);
    assert_eq!((ctl.state.r_foraging, ctl.state.r_ferrying), (0.0, 0.0), "D5: the reward is consumed");

    // A second update at a fresh beacon gets no reward.
    at_beacon_c(&mut ctl, &motes, 0.0, 0.0);
    run(ctl.update_pheromones());
    let second = motes.borrow().memory[&C].read(NOW, &CONFIG).pheromones;
    assert_eq!(second.ferrying, 0.9 * 0.2, "the reward went to the first beacon only");
}

#[test]
fn update_pheromones_sets_values_under_epsilon_to_zero() {
    let motes = Rc::new(RefCell::new(Motes::default()));
    let mut ctl = controller_on(&motes, 1);
    at_beacon_c(&mut ctl, &motes, 5e-10, 2e-10);
    ctl.state.r_ferrying = 0.0;
    ctl.survey.neighbors = vec![neighbor(N, 5.0, 0.0, 1e-10, 1e-10)];
    run(ctl.update_pheromones());
    let written = motes.borrow().memory[&C].read(NOW, &CONFIG).pheromones;
    assert_eq!((written.foraging, written.ferrying), (0.0, 0.0));
}

#[test]
fn update_pheromones_fails_outright_when_c_does_not_answer() {
    let motes = Rc::new(RefCell::new(Motes::default()));
    let mut ctl = controller_on(&motes, 1);
    at_beacon_c(&mut ctl, &motes, 0.3, 0.3);
    ctl.survey.current = None; // c did not answer the survey
    ctl.state.r_foraging = 1.0;
    run(ctl.update_pheromones());
    let untouched = motes.borrow().memory[&C].read(NOW, &CONFIG).pheromones;
    assert_eq!(untouched, Pheromones { foraging: 0.3, ferrying: 0.3, wandering: 0.0 });
    assert_eq!(ctl.state.r_foraging, 0.0, "D5: a failed update consumes the reward too");
}

#[test]
fn decide_mode_heads_home_at_the_end_of_the_trail_without_a_beacon() {
    let mut ctl = controller();
    ctl.state.c = Some(C);
    ctl.survey.current = Some(reading(0.0, 0.4));
    ctl.decide_mode();
    assert_eq!(ctl.state.mode, Mode::Ferrying);

    let mut carrying = controller();
    carrying.state.c = Some(C);
    carrying.state.carrying.push(BeaconId(20));
    carrying.survey.current = Some(reading(0.0, 0.4));
    carrying.decide_mode();
    assert_eq!(carrying.state.mode, Mode::Foraging, "a robot with a beacon extends the graph instead");

    let mut unknown = controller();
    unknown.state.c = Some(C);
    unknown.decide_mode();
    assert_eq!(unknown.state.mode, Mode::Foraging, "D23: an unknown value at c changes nothing");
}

// ---- Surveys and beacons -------------------------------------------------------------

#[test]
fn survey_surroundings_sorts_beacons_by_status_and_never_lists_c() {
    let motes = Rc::new(RefCell::new(Motes::default()));
    let mut ctl = controller_on(&motes, 1);
    place(&motes, C, Status::Deployed, 0.2, 0.0);
    place(&motes, P, Status::Deployed, 0.0, 0.0);
    place(&motes, N, Status::Inactive, 0.0, 0.0);
    place(&motes, BeaconId(13), Status::Deployed, 0.0, 0.0);
    motes.borrow_mut().silent.push(BeaconId(13));
    ctl.state.c = Some(C);
    ctl.body.looks = vec![vec![
        sighting(C, BeaconKind::Regular, 0.5, 0.0),
        sighting(P, BeaconKind::Regular, 10.0, 0.0),
        sighting(N, BeaconKind::Regular, 0.0, 10.0),
        sighting(BeaconId(13), BeaconKind::Regular, -10.0, 0.0),
    ]];
    run(ctl.survey_surroundings());
    let ids = |list: &[Neighbor]| list.iter().map(|b| b.id).collect::<Vec<_>>();
    assert_eq!(ids(&ctl.survey.neighbors), vec![P], "deployed, answering, not c");
    assert_eq!(ids(&ctl.survey.inactive), vec![N]);
    assert_eq!(ctl.survey.current.map(|r| r.pheromones.foraging), Some(0.2), "c's own memory is read");
}

#[test]
fn can_acquire_beacon_needs_room_and_a_beacon_in_reach() {
    let mut ctl = controller();
    assert!(!run(ctl.can_acquire_beacon()), "nothing in sight, not at the nest");
    ctl.survey.inactive = vec![neighbor(N, 3.0, 0.0, 0.0, 0.0)];
    assert!(run(ctl.can_acquire_beacon()));
    ctl.state.carrying.push(BeaconId(20));
    assert!(!run(ctl.can_acquire_beacon()), "the gripper is full");

    let mut at_nest = controller();
    at_nest.body.looks = vec![vec![sighting(NEST, BeaconKind::Nest, 1.0, 0.0)]];
    run(at_nest.body.look(&mut at_nest.survey.seen));
    run(at_nest.survey_surroundings()); // learns which beacon is the nest
    at_nest.state.c = Some(NEST);
    assert!(!run(at_nest.can_acquire_beacon()), "D4: an empty dispenser offers nothing");
    at_nest.body.dispenser.push(BeaconId(40));
    assert!(run(at_nest.can_acquire_beacon()));
}

#[test]
fn try_to_acquire_beacon_takes_one_from_the_dispenser_at_the_nest() {
    let motes = Rc::new(RefCell::new(Motes::default()));
    let mut ctl = controller_on(&motes, 1);
    place(&motes, NEST, Status::Deployed, 0.0, 1.0);
    place(&motes, BeaconId(40), Status::Inactive, 0.0, 0.0);
    ctl.body.looks = vec![vec![sighting(NEST, BeaconKind::Nest, 1.0, 0.0)]];
    ctl.body.dispenser.push(BeaconId(40));
    ctl.state.c = Some(NEST);
    run(ctl.survey_surroundings());
    assert!(run(ctl.can_acquire_beacon()), "the dispenser is offered at the nest only");
    run(ctl.try_to_acquire_beacon());
    assert_eq!(ctl.state.carrying, vec![BeaconId(40)]);
    assert_eq!(ctl.state.c, Some(NEST), "it stays at the nest");
    assert_eq!(motes.borrow().memory[&BeaconId(40)].lock_holder(), Some(RobotId(1)), "carried beacons are locked");
}

#[test]
fn two_robots_contending_for_one_inactive_beacon_never_both_get_it() {
    let motes = Rc::new(RefCell::new(Motes::default()));
    place(&motes, N, Status::Inactive, 0.0, 0.0);
    let mut robots = [controller_on(&motes, 1), controller_on(&motes, 2)];
    for robot in &mut robots {
        robot.survey.inactive = vec![neighbor(N, 3.0, 0.0, 0.0, 0.0)];
        robot.survey.inactive[0].reading.status = Status::Inactive;
    }
    for robot in &mut robots {
        run(robot.try_to_acquire_beacon());
    }
    let holders = robots.iter().filter(|r| r.state.carrying.contains(&N)).count();
    assert_eq!(holders, 1, "exactly one robot carries the beacon");
    assert_eq!(motes.borrow().memory[&N].lock_holder(), Some(RobotId(1)));
    assert_eq!(robots[1].body.log, Vec::<String>::new(), "the loser never drove off");
}

#[test]
fn move_beacon_carries_c_to_the_midpoint_and_releases_every_lock() {
    let motes = Rc::new(RefCell::new(Motes::default()));
    let mut ctl = controller_on(&motes, 1);
    for id in [C, P, N] {
        place(&motes, id, Status::Deployed, 0.5, 0.5);
    }
    ctl.state.c = Some(C);
    ctl.state.p = Some(P);
    ctl.state.n = Some(N);
    ctl.survey.neighbors = vec![neighbor(P, -10.0, 4.0, 0.5, 0.5), neighbor(N, 10.0, 0.0, 0.7, 0.5)];
    run(ctl.move_beacon());
    assert_eq!(ctl.body.log, vec!["pick up 10", "walk 0.0 2.0", "put down 10"]);
    assert!(ctl.state.carrying.is_empty());
    for id in [C, P, N] {
        assert_eq!(motes.borrow().memory[&id].lock_holder(), None, "beacon {} still locked", id.0);
    }
}

#[test]
fn move_beacon_gives_up_and_releases_its_locks_when_one_is_taken() {
    let motes = Rc::new(RefCell::new(Motes::default()));
    let mut ctl = controller_on(&motes, 1);
    for id in [C, P, N] {
        place(&motes, id, Status::Deployed, 0.5, 0.5);
    }
    motes.borrow_mut().memory.get_mut(&N).unwrap().try_lock(RobotId(9));
    ctl.state.c = Some(C);
    ctl.state.p = Some(P);
    ctl.state.n = Some(N);
    ctl.survey.neighbors = vec![neighbor(P, -10.0, 0.0, 0.5, 0.5), neighbor(N, 10.0, 0.0, 0.7, 0.5)];
    run(ctl.move_beacon());
    assert!(ctl.body.log.is_empty(), "nothing moved: {:?}", ctl.body.log);
    assert_eq!(motes.borrow().memory[&C].lock_holder(), None);
    assert_eq!(motes.borrow().memory[&P].lock_holder(), None);
    assert_eq!(motes.borrow().memory[&N].lock_holder(), Some(RobotId(9)), "the other robot's lock stays");
}

#[test]
fn remove_beacon_retires_c_and_takes_it_along() {
    let motes = Rc::new(RefCell::new(Motes::default()));
    let mut ctl = controller_on(&motes, 1);
    place(&motes, C, Status::Deployed, 0.5, 0.5);
    ctl.state.c = Some(C);
    run(ctl.remove_beacon());
    let memory = motes.borrow().memory[&C].read(NOW, &CONFIG);
    assert_eq!(memory.status, Status::Inactive);
    assert_eq!(memory.pheromones, Pheromones::default());
    assert_eq!(ctl.state.carrying, vec![C]);
    assert_eq!(ctl.state.c, None, "D7");
}

#[test]
fn remove_beacon_leaves_c_in_the_field_when_the_gripper_is_full() {
    let motes = Rc::new(RefCell::new(Motes::default()));
    let mut ctl = controller_on(&motes, 1);
    place(&motes, C, Status::Deployed, 0.5, 0.5);
    ctl.state.c = Some(C);
    ctl.state.carrying.push(BeaconId(20));
    run(ctl.remove_beacon());
    assert_eq!(motes.borrow().memory[&C].status(), Status::Inactive);
    assert_eq!(ctl.state.carrying, vec![BeaconId(20)]);
    assert!(ctl.body.log.is_empty());
}

#[test]
fn update_last_used_touches_c() {
    let motes = Rc::new(RefCell::new(Motes::default()));
    let mut ctl = controller_on(&motes, 1);
    motes.borrow_mut().memory.insert(C, BeaconMemory::new(Status::Deployed, Pheromones::default(), 0));
    ctl.state.c = Some(C);
    assert!(motes.borrow().memory[&C].read(NOW + 200, &CONFIG).disused);
    run(ctl.update_last_used());
    assert!(!motes.borrow().memory[&C].read(NOW + 200, &CONFIG).disused);
}

#[test]
fn update_current_beacon_updates_then_marks_c_as_used() {
    let motes = Rc::new(RefCell::new(Motes::default()));
    let mut ctl = controller_on(&motes, 1);
    motes.borrow_mut().memory.insert(C, BeaconMemory::new(Status::Deployed, Pheromones::default(), 0));
    place(&motes, N, Status::Deployed, 0.0, 0.0);
    ctl.state.c = Some(C);
    ctl.survey.current = Some(motes.borrow().memory[&C].read(NOW, &CONFIG));
    ctl.survey.neighbors = vec![neighbor(N, 5.0, 0.0, 0.8, 0.8)];
    ctl.state.r_ferrying = 0.0;
    let mut no_edits = params();
    no_edits.p_optimize = 0.0;
    no_edits.p_remove = 0.0;
    ctl.params = no_edits;
    run(ctl.update_current_beacon());
    let memory = motes.borrow().memory[&C].read(NOW, &CONFIG);
    assert_eq!(memory.pheromones.foraging, 0.9 * 0.8);
    assert!(!memory.disused);
    assert_eq!(ctl.state.n, Some(N));
    // No p, so no path to straighten; one neighbor and c in use, so maybe an occluded path.
    let counters = ctl.state.counters;
    assert_eq!((counters.can_move_unmet_2, counters.can_remove_unmet_3), (1, 1), "{counters:?}");
    assert_eq!(counters.values().iter().sum::<u64>(), 2, "each check is counted once: {counters:?}");
}

// ---- Going places --------------------------------------------------------------------

#[test]
fn go_to_makes_the_target_current_and_the_old_current_previous() {
    let mut ctl = controller();
    ctl.state.c = Some(C);
    ctl.state.n = Some(N);
    run(ctl.go_to(N));
    assert_eq!((ctl.state.p, ctl.state.c, ctl.state.n), (Some(C), Some(N), None));

    ctl.body.travel = Some(Travel::LostSight);
    run(ctl.go_to(P));
    assert_eq!((ctl.state.c, ctl.state.n), (None, None), "a failed GoTo loses c and n");
}

#[test]
fn go_to_counts_each_outcome() {
    let mut ctl = controller();
    for outcome in [Travel::Arrived, Travel::Arrived, Travel::LostSight, Travel::GaveUp, Travel::TargetGone] {
        ctl.body.travel = Some(outcome);
        run(ctl.go_to(N));
    }
    let counters = ctl.state.counters;
    let counted = (counters.goto_arrived, counters.goto_lost_sight, counters.goto_gave_up, counters.goto_target_gone);
    assert_eq!(counted, (2, 1, 1, 1));
}

fn knowing_landmarks() -> TestController {
    let mut ctl = controller();
    ctl.body.looks = vec![vec![sighting(NEST, BeaconKind::Nest, 1.0, 0.0), sighting(FOOD, BeaconKind::Food, 9.0, 0.0)]];
    run(ctl.survey_surroundings());
    ctl
}

#[test]
fn go_to_food_picks_up_a_pellet_and_starts_ferrying() {
    let mut ctl = knowing_landmarks();
    ctl.state.r_ferrying = 0.0;
    run(ctl.go_to(FOOD));
    assert!(ctl.state.food);
    assert_eq!(ctl.state.mode, Mode::Ferrying);
    assert_eq!(ctl.state.r_foraging, 1.0);
}

#[test]
fn go_to_nest_delivers_the_pellet_and_may_return_the_beacon() {
    let motes = Rc::new(RefCell::new(Motes::default()));
    let mut ctl = controller_on(&motes, 1);
    ctl.body.looks = vec![vec![sighting(NEST, BeaconKind::Nest, 1.0, 0.0)]];
    run(ctl.survey_surroundings());
    place(&motes, BeaconId(40), Status::Inactive, 0.0, 0.0);
    motes.borrow_mut().memory.get_mut(&BeaconId(40)).unwrap().try_lock(RobotId(1));
    ctl.body.food = true;
    ctl.state.food = true;
    ctl.state.mode = Mode::Ferrying;
    ctl.state.carrying.push(BeaconId(40));
    run(ctl.go_to(NEST));
    assert_eq!(ctl.body.delivered, 1);
    assert_eq!(ctl.state.mode, Mode::Foraging);
    assert_eq!(ctl.state.r_ferrying, 1.0);
    assert!(ctl.state.carrying.is_empty(), "P_return = 1 returns the beacon");
    assert_eq!(ctl.body.dispenser, vec![BeaconId(40)]);
    assert_eq!(motes.borrow().memory[&BeaconId(40)].lock_holder(), None);
}

#[test]
fn deploy_places_the_beacon_in_the_largest_gap_and_makes_it_current() {
    let motes = Rc::new(RefCell::new(Motes::default()));
    let mut ctl = controller_on(&motes, 1);
    place(&motes, BeaconId(20), Status::Inactive, 0.0, 0.0);
    motes.borrow_mut().memory.get_mut(&BeaconId(20)).unwrap().try_lock(RobotId(1));
    ctl.state.c = Some(C);
    ctl.state.carrying.push(BeaconId(20));
    ctl.survey.neighbors = vec![neighbor(C, 10.0, 0.0, 0.0, 0.0)];
    run(ctl.deploy());
    // One neighbor ahead: the gap's middle is straight behind, at 0.9 x 15.
    assert_eq!(ctl.body.log, vec!["walk -13.5 0.0", "look", "put down 20"]);
    assert_eq!((ctl.state.p, ctl.state.c), (Some(C), Some(BeaconId(20))));
    let memory = motes.borrow().memory[&BeaconId(20)].read(NOW, &CONFIG);
    assert_eq!((memory.status, memory.lock), (Status::Deployed, None));
}

#[test]
fn deploy_fails_when_blocked_and_keeps_the_beacon() {
    let mut ctl = deployable();
    ctl.state.c = Some(C);
    ctl.body.walk = Some(Walk::RobotOnSpot);
    run(ctl.deploy());
    assert_eq!(ctl.state.carrying, vec![BeaconId(20)]);
    assert_eq!(ctl.state.c, None);
    assert!(ctl.state.deploy_failed);
}

#[test]
fn deploy_counts_its_tries_and_each_failure_by_its_reason() {
    let mut ctl = deployable();
    let walks = [Walk::Arrived, Walk::RobotOnSpot, Walk::Wall, Walk::Wall, Walk::GaveUp, Walk::TooLong];
    for walk in walks {
        ctl.state.c = Some(C);
        ctl.body.walk = Some(walk);
        ctl.body.looks = vec![vec![sighting(BeaconId(50), BeaconKind::Regular, 1.0, 0.0)]]; // fails D12
        run(ctl.deploy());
    }
    let c = ctl.state.counters;
    assert_eq!(c.deploy_tries, 6);
    let failures = (c.deploy_failed_spot_check, c.deploy_failed_robot_on_spot, c.deploy_failed_wall, c.deploy_failed_gave_up, c.deploy_failed_too_long);
    assert_eq!((c.deploys, failures), (0, (1, 1, 2, 1, 1)));
}

#[test]
fn deploy_fails_when_an_unseen_beacon_is_close_to_the_spot() {
    let mut ctl = deployable();
    ctl.state.c = Some(C);
    ctl.body.looks = vec![vec![sighting(BeaconId(50), BeaconKind::Regular, 1.0, 0.0)]];
    run(ctl.deploy());
    assert!(ctl.state.deploy_failed, "D12: a beacon 1 unit from the spot (under 0.1 x 15), not seen before");
    let mut known = deployable();
    known.state.c = Some(C);
    known.survey.seen = vec![sighting(BeaconId(50), BeaconKind::Regular, 15.0, 0.0)];
    known.body.looks = vec![vec![sighting(BeaconId(50), BeaconKind::Regular, 1.0, 0.0)]];
    run(known.deploy());
    assert!(!known.state.deploy_failed, "a beacon seen in the survey does not fail the deployment");
    let mut farther = deployable();
    farther.state.c = Some(C);
    farther.body.looks = vec![vec![sighting(BeaconId(50), BeaconKind::Regular, 2.0, 0.0)]];
    run(farther.deploy());
    assert!(!farther.state.deploy_failed, "D12 revised: a new beacon 2 units away is not very close");
    assert_eq!(farther.state.counters.deploys, 1);
}

#[test]
fn panic_forgets_p_spirals_and_loses_c() {
    let mut ctl = controller();
    ctl.state.c = Some(C);
    ctl.state.p = Some(P);
    run(ctl.panic());
    assert_eq!(ctl.body.log, vec!["spiral ignoring Some(10)"]);
    assert_eq!((ctl.state.p, ctl.state.c), (None, None));
    assert_eq!((ctl.state.counters.panics_found_network, ctl.state.counters.panics_gave_up), (1, 0));
}

#[test]
fn decide_and_go_goes_for_the_food_when_foraging_and_in_sight() {
    let mut ctl = controller();
    let mut food = neighbor(FOOD, 5.0, 0.0, 1.0, 0.0);
    food.kind = BeaconKind::Food;
    ctl.survey.neighbors = vec![neighbor(N, 3.0, 0.0, 0.0, 0.0), food];
    run(ctl.decide_and_go());
    assert_eq!(ctl.body.log, vec!["travel 1"]);
}

#[test]
fn decide_and_go_follows_n_then_deploys_then_wanders_then_panics() {
    let mut follow = controller();
    follow.survey.neighbors = vec![neighbor(N, 3.0, 0.0, 0.0, 0.0)];
    follow.state.n = Some(N);
    run(follow.decide_and_go());
    assert_eq!(follow.body.log, vec!["travel 12"]);

    let mut deploy = controller();
    deploy.state.carrying.push(BeaconId(20));
    run(deploy.decide_and_go());
    assert_eq!(deploy.body.log[0].split(' ').next(), Some("walk"), "nothing in sight: deploy");

    let mut wander = controller();
    let mut less_visited = neighbor(P, -3.0, 0.0, 0.0, 0.0);
    less_visited.reading.pheromones.wandering = -1.0;
    let mut more_visited = neighbor(N, 3.0, 0.0, 0.0, 0.0);
    more_visited.reading.pheromones.wandering = -4.0;
    wander.survey.neighbors = vec![more_visited, less_visited];
    run(wander.decide_and_go());
    assert_eq!(wander.body.log, vec!["travel 11"]);

    let mut lost = controller();
    run(lost.decide_and_go());
    assert_eq!(lost.body.log, vec!["spiral ignoring None"]);
}

#[test]
fn decide_and_go_explores_a_random_neighbor_for_the_countdown() {
    let mut ctl = controller();
    ctl.params.explore = ExploreParams { p_explore: 1.0, countdown: 2 };
    ctl.survey.neighbors = vec![neighbor(N, 3.0, 0.0, 0.0, 0.0)];
    run(ctl.decide_and_go());
    assert_eq!(ctl.body.log, vec!["travel 12"]);
    assert_eq!(ctl.state.countdown, 1);
}

#[test]
fn loop_iteration_from_the_start_walks_to_the_nest_and_counts_itself() {
    let motes = Rc::new(RefCell::new(Motes::default()));
    let mut ctl = controller_on(&motes, 1);
    place(&motes, NEST, Status::Deployed, 0.0, 0.0);
    ctl.body.looks = vec![vec![sighting(NEST, BeaconKind::Nest, 3.0, 0.0)]];
    run(ctl.loop_iteration());
    assert_eq!(ctl.body.log, vec!["look", "travel 0"]);
    assert_eq!(ctl.state.c, Some(NEST));
    assert_eq!(ctl.state.loop_iterations, 1);
    assert!(ctl.body.reports >= 2, "the state is reported before each motor program");

    // Second iteration: at the nest it takes a beacon from the dispenser (P_acquire = 1),
    // rewards the nest, and with nothing else in sight deploys the beacon at once.
    ctl.body.dispenser.push(BeaconId(40));
    place(&motes, BeaconId(40), Status::Inactive, 0.0, 0.0);
    run(ctl.loop_iteration());
    let nest = motes.borrow().memory[&NEST].read(NOW, &CONFIG);
    assert_eq!(nest.pheromones.ferrying, 1.0, "the nest got the ferrying reward");
    let deployed = motes.borrow().memory[&BeaconId(40)].read(NOW, &CONFIG);
    assert_eq!((deployed.status, deployed.lock), (Status::Deployed, None));
    assert_eq!((ctl.state.p, ctl.state.c), (Some(NEST), Some(BeaconId(40))));
    assert!(ctl.state.carrying.is_empty());
}

#[test]
fn rand_is_never_true_at_zero_and_always_at_one() {
    let mut ctl = controller();
    let draws: Vec<(bool, bool)> = (0..1000).map(|_| (ctl.rand(0.0), ctl.rand(1.0))).collect();
    assert!(draws.iter().all(|&(zero, one)| !zero && one));
    let heads = (0..10_000).filter(|_| ctl.rand(0.25)).count();
    assert!((2300..2700).contains(&heads), "Rand(0.25) came up {heads} times in 10,000");
}

#[test]
fn a_reward_is_dropped_when_the_robot_loses_its_place_before_updating() {
    // The robot starts believing it was just rewarded at the nest, with c unknown; its first
    // beacon must not get that reward (D5).
    let motes = Rc::new(RefCell::new(Motes::default()));
    let mut ctl = controller_on(&motes, 1);
    place(&motes, N, Status::Deployed, 0.0, 0.0);
    ctl.body.looks = vec![vec![sighting(N, BeaconKind::Regular, 3.0, 0.0)]];
    assert_eq!(ctl.state.r_ferrying, 1.0);
    run(ctl.loop_iteration()); // c unknown: no update, goes to N
    assert_eq!(ctl.state.c, Some(N));
    run(ctl.loop_iteration()); // updates N
    let at_n = motes.borrow().memory[&N].read(NOW, &CONFIG).pheromones;
    assert_eq!(at_n.ferrying, 0.0, "the nest's reward leaked to another beacon");
}

#[test]
fn can_deploy_knows_no_place_after_moving_a_beacon() {
    let mut ctl = deployable();
    ctl.survey.moved_since = true;
    assert_eq!(ctl.can_deploy(&ctl.survey.neighbors), Err(Unmet(3)), "D44: the bearings are stale");
}

#[test]
fn can_deploy_sees_a_crowd_of_any_size_around_the_robot() {
    let ctl = deployable();
    assert_eq!(ctl.can_deploy(&ring(100)), Err(Unmet(3)), "100 neighbors leave gaps of 3.6 degrees");
    let mut half = ring(100);
    half.retain(|b| b.offset.y > 1e-9);
    assert_eq!(ctl.can_deploy(&half), Ok(()), "a half ring leaves a gap of about 180 degrees");
}
