//! Whole-world tests: runs of small scenarios checked step by step.

use proptest::prelude::*;

use crate::program::Program;
use crate::scenario::*;
use crate::world::Place;
use crate::fixtures::{defaults, validation};
use crate::{Simulation, World};
use forage_core::{BeaconId, RobotId, Vec2};

/// Every invariant that must hold between any two steps.
fn check_invariants(world: &World, total_beacons: usize) {
    let c = &world.constants;
    let r = c.robots.radius;
    let released: Vec<RobotId> = world.robots.ids().filter(|&i| world.robots[i].released).collect();
    for &i in &released {
        let p = world.robots[i].position;
        assert!(
            p.x >= r - 1e-9 && p.x <= c.field.width - r + 1e-9 && p.y >= r - 1e-9 && p.y <= c.field.height - r + 1e-9,
            "step {}: robot {i:?} at {p:?} leaves the field",
            world.step
        );
        for &j in &released {
            if j > i {
                let d = p.distance(world.robots[j].position);
                assert!(d >= 2.0 * r - 1e-9, "step {}: robots {i:?} and {j:?} overlap ({d} < {})", world.step, 2.0 * r);
            }
        }
        for landmark in world.beacons.landmarks() {
            let landmark = world.beacons.get(landmark);
            let d = p.distance(landmark.position);
            assert!(d >= landmark.radius + r - 1e-9, "step {}: robot {i:?} inside a landmark", world.step);
        }
        assert!(world.walls.clear(p, r - 1e-9), "step {}: robot {i:?} at {p:?} in a wall", world.step);
    }
    let regular = &world.beacons.list[world.beacons.landmarks().count()..];
    assert_eq!(regular.len(), total_beacons, "beacons appeared or vanished");
    let carried: u32 = world.robots.iter().map(|r| r.beacons_carried).sum();
    let carried_beacons = regular.iter().filter(|b| matches!(b.place, Place::Carried(_))).count();
    assert_eq!(carried as usize, carried_beacons, "step {}: grippers and beacons disagree", world.step);
    let in_dispenser = regular.iter().filter(|b| b.place == Place::Dispenser).count();
    assert_eq!(in_dispenser, world.beacons.dispenser.len(), "step {}: dispenser out of sync", world.step);
}

#[test]
fn defaults_deploy_beacons_and_conserve_them_at_every_step() {
    let mut scenario = defaults();
    scenario.steps = 3200;
    let mut sim = Simulation::new(&scenario, 3).unwrap();
    while !sim.finished() {
        sim.step();
        check_invariants(sim.world(), 160);
    }
    for row in sim.measurements() {
        let total = row.beacons_in_field + row.beacons_carried + row.beacons_in_dispenser + row.beacons_removed;
        assert_eq!(total, 160, "beacons not conserved at step {}: {row:?}", row.step);
    }
    let last = sim.measurements().last().unwrap();
    assert!(last.beacons_deployed > 0, "no beacon deployed in 3200 steps: {last:?}");
    assert_eq!(last.robots_released, 100);
}

#[test]
fn every_robot_step_is_booked_once_and_the_counters_add_up() {
    let mut scenario = defaults();
    scenario.steps = 4000;
    let mut sim = Simulation::new(&scenario, 3).unwrap();
    sim.run_to_end();
    let rows = sim.measurements();
    let mut previous_step = 0;
    for row in rows {
        let t = &row.time_use;
        let booked = t.time_in_nest + t.time_surveying + t.time_travelling + t.time_waiting_for_sight + t.time_walking + t.time_spiralling;
        assert_eq!(booked, 100 * (row.step - previous_step), "step {}: {t:?}", row.step);
        previous_step = row.step;
    }
    let total = rows.iter().fold(forage_core::Counters::ZERO, |sum, row| sum.plus(&row.counters));
    let telemetry = sim.world().robots.iter().fold(forage_core::Counters::ZERO, |sum, r| sum.plus(&r.telemetry.counters));
    assert_eq!(total, telemetry, "the windows do not add up to the robots' own counts");
    let last = rows.last().unwrap();
    // Without removal, moves or strips, every beacon deployed is still deployed.
    assert_eq!(total.deploys, last.beacons_deployed);
    assert_eq!(total.acquired_from_dispenser - total.beacons_returned, 160 - last.beacons_in_dispenser);
    let outcomes = total.deploys + total.deploy_failed_robot_on_spot + total.deploy_failed_wall + total.deploy_failed_gave_up
        + total.deploy_failed_too_long + total.deploy_failed_spot_check;
    assert!(total.deploy_tries >= outcomes && total.deploy_tries - outcomes <= 100, "{total:?}");
    assert_eq!(total.deploy_failed_gave_up, 0, "D30 revised: a deploy walk never gives up");
    let picked: u64 = rows.iter().map(|row| row.time_use.pellets_picked_up).sum();
    assert!(picked >= last.pellets_delivered && picked - last.pellets_delivered <= 100);
}

#[test]
fn validation_delivers_food_along_the_preset_trail() {
    let mut sim = Simulation::new(&validation(), 1).unwrap();
    while !sim.finished() {
        sim.step();
        check_invariants(sim.world(), 26);
    }
    let rows = sim.measurements();
    assert_eq!(rows.iter().map(|r| r.step).collect::<Vec<_>>(), vec![800, 1600, 2400, 3200]);
    assert!(rows[3].pellets_delivered > 0, "8 robots delivered nothing in an hour: {rows:?}");
}

#[test]
fn same_seed_gives_the_same_run_and_another_seed_another() {
    let mut scenario = validation();
    scenario.steps = 1600;
    let run = |seed| {
        let mut sim = Simulation::new(&scenario, seed).unwrap();
        sim.run_to_end();
        let positions: Vec<_> = sim.world().robots.iter().map(|r| (r.position.x.to_bits(), r.position.y.to_bits())).collect();
        format!("{:?} {:?}", sim.measurements(), positions)
    };
    assert_eq!(run(5), run(5), "a run is not a pure function of scenario and seed");
    assert_ne!(run(5), run(6), "the seed has no effect");
}

#[test]
fn equal_runs_have_equal_digests_and_a_step_changes_it() {
    let scenario = validation();
    let (mut a, mut b) = (Simulation::new(&scenario, 2).unwrap(), Simulation::new(&scenario, 2).unwrap());
    a.advance(300);
    b.advance(300);
    assert_eq!(a.state_digest(), b.state_digest());
    b.advance(1);
    assert_ne!(a.state_digest(), b.state_digest(), "the digest missed a step");
    let mut c = Simulation::new(&scenario, 3).unwrap();
    c.advance(300);
    assert_ne!(a.state_digest(), c.state_digest(), "the digest missed the seed");
}

#[test]
fn an_amended_run_changes_only_what_a_fork_may_change() {
    let scenario = validation();
    let mut sim = Simulation::new(&scenario, 2).unwrap();
    sim.advance(500);
    let before = sim.state_digest();
    let mut controller_change = scenario.clone();
    controller_change.probabilities.p_follow = 0.5;
    let mut fixed_change = scenario.clone();
    fixed_change.robots.count += 1;
    let mut past_event = scenario.clone();
    past_event.events.push(EventSpec::StripRemoval { step: 400, width: 10.0 });
    let mut too_short = scenario.clone();
    too_short.steps = 500;
    for refused in [controller_change, fixed_change, past_event, too_short] {
        assert!(sim.amend(&refused).is_err(), "a fork took {refused:?}");
        assert_eq!(sim.state_digest(), before, "a refused fork changed the run");
    }
    let mut fork = scenario.clone();
    fork.probabilities.p_occlude = 0.5;
    fork.world.lost_sight_wait = 3;
    fork.steps = 5000;
    fork.events.push(EventSpec::StripRemoval { step: 600, width: 10.0 });
    sim.amend(&fork).unwrap();
    assert_eq!(sim.world().constants.probabilities.p_occlude, 0.5);
    assert_eq!(sim.total_steps(), 5000);
    assert_ne!(sim.state_digest(), before, "the digest covers the constants");
    sim.advance(200);
    assert!(sim.world().beacons.list.iter().any(|b| b.place == Place::Removed), "the new event acted");
}

#[test]
fn staggered_release_sends_robots_out_one_at_a_time() {
    let mut sim = Simulation::new(&validation(), 1).unwrap();
    let mut released_at = vec![];
    for _ in 0..40 {
        sim.step();
        let released = sim.world().robots.iter().filter(|r| r.released).count();
        released_at.push(released);
    }
    // A survey of 7 steps at 1 rad/step: one robot every 4 steps (half a survey).
    assert_eq!(released_at[0], 1);
    assert_eq!(released_at[3], 1);
    assert_eq!(released_at[4], 2);
    assert_eq!(*released_at.last().unwrap(), 8);
}

#[test]
fn strip_removal_removes_the_strip_and_pushes_robots_out() {
    let mut scenario = defaults();
    scenario.steps = 13_000;
    scenario.events = vec![EventSpec::StripRemoval { step: 12_800, width: 40.0 }]; // D19
    let mut sim = Simulation::new(&scenario, 2).unwrap();
    sim.advance(12_799);
    let in_strip = |sim: &Simulation| {
        sim.world().beacons.list[2..].iter().filter(|b| b.place == Place::Field && (b.position.x - 50.0).abs() <= 20.0).count()
    };
    let before = in_strip(&sim);
    assert!(before > 0, "the swarm should have deployed into the strip by hour 4");
    sim.step();
    assert_eq!(in_strip(&sim), 0, "beacons left in the strip");
    let removed = sim.world().beacons.list.iter().filter(|b| b.place == Place::Removed).count();
    assert_eq!(removed, before);
    for robot in sim.world().robots.iter().filter(|r| r.released) {
        assert!((robot.position.x - 50.0).abs() >= 20.0 + 0.5 - 1e-9, "robot left inside the strip at {:?}", robot.position);
    }
    check_invariants(sim.world(), 160);
    sim.run_to_end();
    let last = sim.measurements().last().unwrap();
    assert_eq!(last.beacons_removed as usize, removed, "removed beacons never come back");
}

#[test]
fn every_robot_starts_at_the_nest_and_first_walks_to_it() {
    let mut scenario = defaults();
    scenario.robots.count = 4;
    let mut sim = Simulation::new(&scenario, 9).unwrap();
    sim.advance(200);
    let nest = sim.world().beacons.get(sim.world().beacons.nests[0]).position;
    for robot in sim.world().robots.iter() {
        assert!(robot.position.distance(nest) < 25.0, "robot wandered off at once: {:?}", robot.position);
        assert!(robot.telemetry.loop_iterations >= 1, "robot never completed a loop iteration");
        assert!(!matches!(robot.program, Program::Idle), "robot never started");
    }
}

#[test]
fn too_many_robots_to_stand_around_the_nest_at_once_is_a_setup_error() {
    let mut scenario = validation();
    scenario.robots.count = 400;
    scenario.robots.release = Release::Together;
    let error = Simulation::new(&scenario, 1).err().expect("400 robots of radius 2 cannot stand at once");
    assert!(error.0.starts_with("robots.count = 400: robots"), "unexpected message: {error}");
}

#[test]
fn staggered_robots_wait_in_the_nest_for_a_free_place() {
    let mut scenario = validation();
    scenario.robots.count = 128; // the paper's "paralyzed" swarm: more than fit at once
    scenario.steps = 800;
    let mut sim = Simulation::new(&scenario, 1).unwrap();
    while !sim.finished() {
        sim.step();
        check_invariants(sim.world(), 26);
    }
    let released = sim.world().robots.iter().filter(|r| r.released).count();
    assert!(released > 8 && released <= 128, "{released} robots released");
}

fn small_world() -> impl Strategy<Value = (Scenario, u64)> {
    (
        (30.0f64..80.0, 30.0f64..80.0),
        1u32..30,
        0.3f64..2.0,
        (0.0f64..1.0, 0.0f64..1.0, 0.0f64..1.0),
        any::<u64>(),
    )
        .prop_map(|((width, height), count, radius, (p_occlude, p_give_up, p_deploy), seed)| {
            let mut s = defaults();
            s.steps = 400;
            s.field = FieldSpec { width, height, ..s.field.clone() };
            s.nests = Landmarks(vec![LandmarkSpec { x: width * 0.2, y: height * 0.2, radius: 3.0 * radius, foraging: 0.0, ferrying: 0.0 }]);
            s.foods = Landmarks(vec![LandmarkSpec { x: width * 0.8, y: height * 0.8, radius: 3.0 * radius, foraging: 0.0, ferrying: 0.0 }]);
            s.robots.count = count;
            s.robots.radius = radius;
            s.world.detour_distance = 2.0 * radius;
            s.beacons.range = width.min(height) / 3.0;
            s.beacons.total = 20;
            s.probabilities.p_occlude = p_occlude;
            s.probabilities.p_give_up = p_give_up;
            s.probabilities.p_deploy = p_deploy;
            (s, seed)
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// Robots never overlap each other or the landmarks, never leave the field, and
    /// beacons are conserved, at every step of random scenarios.
    #[test]
    fn robots_never_overlap_or_leave_the_field((scenario, seed) in small_world()) {
        let mut sim = match Simulation::new(&scenario, seed) {
            Ok(sim) => sim,
            Err(_) => return Ok(()), // too many robots for this field: refused, not run
        };
        while !sim.finished() {
            sim.step();
            check_invariants(sim.world(), 20);
        }
    }
}


/// Counts heap allocations made by the current thread, so the test below sees only its own.
mod allocations {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    pub struct Counting;

    thread_local! {
        pub static COUNT: Cell<u64> = const { Cell::new(0) };
    }

    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            COUNT.with(|count| count.set(count.get() + 1));
            unsafe { System.alloc(layout) }
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            unsafe { System.dealloc(ptr, layout) }
        }
    }

    #[global_allocator]
    static GLOBAL: Counting = Counting;
}

#[test]
fn stepping_a_warm_world_allocates_almost_nothing() {
    let mut scenario = defaults();
    scenario.steps = 12_000;
    let mut sim = Simulation::new(&scenario, 3).unwrap();
    sim.advance(8_000); // warm-up: buffers and grid cells reach their working size
    let before = allocations::COUNT.with(|c| c.get());
    sim.advance(4_000);
    let allocated = allocations::COUNT.with(|c| c.get()) - before;
    let robot_steps = 100 * 4_000;
    // Measurement rows and the odd buffer growth remain; nothing per robot per step.
    assert!(allocated * 1000 < robot_steps, "{allocated} allocations in {robot_steps} robot-steps");
}

// ---- Focused tests of the world's rules, on a hand-placed world -------------------------

mod rules {
    use forage_core::{BeaconId, LinkError, RobotId, Travel, Vec2, Walk};

    use super::defaults;
    use crate::motion::advance_programs;
    use crate::program::{Program, SpiralState, TravelState};
    use crate::port::{Reply, Request};
    use crate::scenario::{PlacedBeacon, PlacedStatus, Scenario};
    use crate::sensing::check_sight;
    use crate::world::{Answer, Place, World};

    /// The defaults' field with two robots and one deployed beacon at (50, 50).
    fn scenario() -> Scenario {
        let mut s = defaults();
        s.robots.count = 2;
        s.beacons.total = 1;
        s.beacons.placed = vec![PlacedBeacon { x: 50.0, y: 50.0, status: PlacedStatus::Deployed, foraging: 0.0, ferrying: 0.0 }];
        s
    }

    const BEACON: BeaconId = BeaconId(2);

    fn world_with(scenario: &Scenario, robots: &[(f64, f64)]) -> World {
        let mut world = World::new(scenario, 1).unwrap();
        for (i, &(x, y)) in world.robots.ids().zip(robots) {
            let robot = &mut world.robots[i];
            robot.position = Vec2::new(x, y);
            robot.released = true;
            world.robot_grid.insert(i.0, Vec2::new(x, y));
        }
        world
    }

    /// D54: a food source moved onto a robot and a beacon pushes both out to its rim; a
    /// robot elsewhere stays where it is.
    #[test]
    fn a_food_moved_onto_a_robot_and_a_beacon_pushes_both_to_its_rim() {
        let mut world = world_with(&scenario(), &[(50.5, 50.0), (20.0, 20.0)]);
        crate::events::move_food(&mut world, 0, Vec2::new(50.0, 50.0));
        let food = world.beacons.get(world.beacons.foods[0]);
        assert_eq!(food.position, Vec2::new(50.0, 50.0));
        let rim = food.radius + world.constants.robots.radius;
        let spacing = 2.2 * world.constants.robots.radius;
        for (what, at) in [("robot", world.robots[RobotId(0)].position), ("beacon", world.beacons.get(BEACON).position)] {
            let distance = at.distance(food.position);
            assert!(distance >= rim && distance <= rim + spacing, "the {what} at {at:?}, {distance} from the food's centre");
        }
        assert!(crate::motion::is_free(&world, world.robots[RobotId(0)].position, Some(RobotId(0))));
        let mut found = false;
        world.beacons.grid.for_each_near(world.beacons.get(BEACON).position, 0.1, |id, _| found |= id == BEACON.0);
        assert!(found, "the beacon grid knows where the beacon went");
        assert_eq!(world.robots[RobotId(1)].position, Vec2::new(20.0, 20.0));
    }

    /// D54 with a thin wall beside the new place and the rim taken by robots all round: the
    /// robot is pushed out on its own side of the wall, never through it.
    #[test]
    fn a_robot_pushed_by_a_moving_food_stays_on_its_side_of_a_wall() {
        let mut walled = scenario();
        walled.robots.count = 13;
        walled.field.walls = vec![crate::scenario::WallSpec { points: vec![(52.3, 40.0), (52.3, 60.0)], closed: false }];
        // The rim's first ring of places (2.11 out, every 30 degrees), each taken.
        let ring = (0..12).map(|j| {
            let angle = f64::from(j) * std::f64::consts::TAU / 12.0;
            (50.0 + 2.11 * angle.cos(), 50.0 + 2.11 * angle.sin())
        });
        let robots: Vec<(f64, f64)> = std::iter::once((51.0, 50.0)).chain(ring).collect();
        let mut world = world_with(&walled, &robots);
        let before = world.robots[RobotId(0)].position;
        crate::events::move_food(&mut world, 0, Vec2::new(50.0, 50.0));
        let after = world.robots[RobotId(0)].position;
        let rim = world.beacons.get(world.beacons.foods[0]).radius + world.constants.robots.radius;
        assert!(after.distance(Vec2::new(50.0, 50.0)) >= rim && after.x < 53.0, "pushed to {after:?}");
        assert!(!world.walls.between(before, after) && crate::motion::is_free(&world, after, Some(RobotId(0))));
    }

    fn steps(world: &mut World, count: usize) {
        for _ in 0..count {
            world.step += 1;
            advance_programs(world);
            check_sight(world);
        }
    }

    fn start(world: &mut World, robot: RobotId, request: Request) {
        match world.handle(robot, request) {
            Answer::Started(program) => world.robots[robot].program = program,
            Answer::Reply(reply) => panic!("{request:?} finished at once with {reply:?}"),
        }
    }

    #[test]
    fn a_robot_next_to_a_beacon_occludes_it_with_p_occlude() {
        let mut hidden = scenario();
        hidden.probabilities.p_occlude = 1.0;
        let mut world = world_with(&hidden, &[(40.0, 50.0), (51.0, 50.0)]);
        let mut seen = Vec::new();
        world.look_around(RobotId(0), &mut seen);
        assert!(!seen.iter().any(|s| s.beacon == BEACON), "a robot beside the beacon hides it at P_occlude = 1");
        world.look_around(RobotId(1), &mut seen);
        assert!(seen.iter().any(|s| s.beacon == BEACON), "a robot does not occlude a beacon from itself");

        let mut clear = scenario();
        clear.probabilities.p_occlude = 1.0;
        let mut far = world_with(&clear, &[(40.0, 50.0), (60.0, 50.0)]);
        far.look_around(RobotId(0), &mut seen);
        assert!(seen.iter().any(|s| s.beacon == BEACON), "a robot 10 units away is not next to the beacon");
    }

    #[test]
    fn sightings_are_in_the_robot_frame() {
        let mut world = world_with(&scenario(), &[(40.0, 50.0), (90.0, 10.0)]);
        world.robots[RobotId(0)].heading = Vec2::new(0.0, 1.0); // facing +y: the beacon is to the right
        let mut seen = Vec::new();
        world.look_around(RobotId(0), &mut seen);
        let offset = seen.iter().find(|s| s.beacon == BEACON).unwrap().offset;
        assert!((offset - Vec2::new(0.0, -10.0)).length() < 1e-12, "offset {offset:?}");
    }

    #[test]
    fn an_unreliable_mote_does_not_answer() {
        let mut silent = scenario();
        silent.probabilities.p_unreliable = 1.0;
        let mut world = world_with(&silent, &[(40.0, 50.0), (90.0, 10.0)]);
        let reply = world.handle(RobotId(0), Request::Read(BEACON));
        assert_eq!(reply, Answer::Reply(Reply::Reading(Err(LinkError::NoReply))));
        let mut reliable = world_with(&scenario(), &[(40.0, 50.0), (90.0, 10.0)]);
        assert!(matches!(reliable.handle(RobotId(0), Request::Read(BEACON)), Answer::Reply(Reply::Reading(Ok(_)))));
    }

    #[test]
    fn a_target_gone_is_waited_for_then_given_up() {
        let mut world = world_with(&scenario(), &[(30.0, 50.0), (90.0, 10.0)]);
        start(&mut world, RobotId(0), Request::TravelTo(BEACON));
        world.beacons.take_from_field(BEACON, Place::Removed);
        steps(&mut world, 19);
        assert!(matches!(world.robots[RobotId(0)].program, Program::Travel(TravelState { waiting: Some(_), .. })));
        steps(&mut world, 1); // sight check at 10, then a wait of 10
        assert_eq!(world.robots[RobotId(0)].program, Program::Finished(Reply::Travel(Travel::TargetGone)));
    }

    /// A trip to the beacon at (50, 50) from (30, 50) with robot 1 parked next to the
    /// beacon, where it hides the beacon from any look at P_occlude = 1.
    fn trip_past_an_occluder(occlusion_in_travel: bool) -> World {
        let mut s = scenario();
        s.probabilities.p_occlude = 1.0;
        s.world.occlusion_in_travel = occlusion_in_travel;
        let mut world = world_with(&s, &[(30.0, 50.0), (50.0, 52.0)]);
        start(&mut world, RobotId(0), Request::TravelTo(BEACON));
        steps(&mut world, 30);
        world
    }

    #[test]
    fn occlusion_is_not_drawn_again_on_the_way_to_a_target() {
        // D21 revised: the robot saw its target when it chose it; hiding robots do not stop it.
        let world = trip_past_an_occluder(false);
        assert!(matches!(world.robots[RobotId(0)].program, Program::Travel(TravelState { waiting: None, .. })), "{:?}", world.robots[RobotId(0)].program);
    }

    #[test]
    fn occlusion_in_travel_restores_the_first_reading_of_d21() {
        let world = trip_past_an_occluder(true);
        assert_eq!(world.robots[RobotId(0)].program, Program::Finished(Reply::Travel(Travel::LostSight)));
    }

    /// How often the beacon is hidden from robot 0 in 2,000 looks, with four robots next
    /// to it, at P_occlude = 0.5.
    fn hidden_share(per_robot: bool) -> f64 {
        let mut s = scenario();
        s.robots.count = 5;
        s.probabilities.p_occlude = 0.5;
        s.world.occlusion_per_robot = per_robot;
        let mut world = world_with(&s, &[(40.0, 50.0), (51.5, 50.0), (48.5, 50.0), (50.0, 51.5), (50.0, 48.5)]);
        let looks = 2_000;
        let hidden = (0..looks).filter(|_| world.occluded(RobotId(0), BEACON)).count();
        hidden as f64 / looks as f64
    }

    #[test]
    fn each_robot_next_to_a_beacon_draws_occlusion_unless_one_draw_per_look_is_asked() {
        let each = hidden_share(true);
        assert!((each - (1.0 - 0.5f64.powi(4))).abs() < 0.03, "four robots at 0.5 each hide it {each} of the time");
        let once = hidden_share(false);
        assert!((once - 0.5).abs() < 0.04, "one draw at 0.5 hides it {once} of the time");
    }

    #[test]
    fn a_bump_gives_up_with_p_give_up() {
        let mut quitter = scenario();
        quitter.probabilities.p_give_up = 1.0;
        let mut world = world_with(&quitter, &[(45.0, 50.0), (46.2, 50.0)]);
        start(&mut world, RobotId(0), Request::TravelTo(BEACON));
        steps(&mut world, 3);
        assert_eq!(world.robots[RobotId(0)].program, Program::Finished(Reply::Travel(Travel::GaveUp)));
    }

    #[test]
    fn a_bump_without_giving_up_goes_around_and_arrives() {
        let mut stubborn = scenario();
        stubborn.probabilities.p_give_up = 0.0;
        let mut world = world_with(&stubborn, &[(45.0, 50.0), (47.0, 50.0)]);
        start(&mut world, RobotId(0), Request::TravelTo(BEACON));
        steps(&mut world, 200);
        assert_eq!(world.robots[RobotId(0)].program, Program::Finished(Reply::Travel(Travel::Arrived)));
        assert!(world.robots[RobotId(0)].position.distance(Vec2::new(50.0, 50.0)) <= 2.0 + 1e-6);
    }

    #[test]
    fn a_walk_is_blocked_by_a_wall_or_a_robot_at_the_spot() {
        let mut world = world_with(&scenario(), &[(40.0, 50.0), (60.0, 50.0)]);
        start(&mut world, RobotId(0), Request::WalkTo(Vec2::new(-45.0, 0.0))); // through the left wall
        steps(&mut world, 400);
        assert_eq!(world.robots[RobotId(0)].program, Program::Finished(Reply::Walk(Walk::Wall)));

        let mut world = world_with(&scenario(), &[(40.0, 50.0), (60.0, 50.0)]);
        start(&mut world, RobotId(0), Request::WalkTo(Vec2::new(20.0, 0.0))); // onto robot 1
        steps(&mut world, 200);
        assert_eq!(world.robots[RobotId(0)].program, Program::Finished(Reply::Walk(Walk::RobotOnSpot)));

        let mut world = world_with(&scenario(), &[(40.0, 50.0), (60.0, 50.0)]);
        start(&mut world, RobotId(0), Request::WalkTo(Vec2::new(0.0, 15.0))); // 15 to the left: clear
        steps(&mut world, 200);
        assert_eq!(world.robots[RobotId(0)].program, Program::Finished(Reply::Walk(Walk::Arrived)));
        assert!((world.robots[RobotId(0)].position - Vec2::new(40.0, 65.0)).length() < 1e-9);
    }

    /// A walk 15 units ahead with robot 1 standing half-way, at P_give_up = 1.
    fn walk_through(walk_gives_up: bool, walk_max_steps: u64) -> World {
        let mut s = scenario();
        s.probabilities.p_give_up = 1.0;
        s.world.walk_gives_up = walk_gives_up;
        s.world.walk_max_steps = walk_max_steps;
        let mut world = world_with(&s, &[(40.0, 50.0), (47.5, 50.0)]);
        start(&mut world, RobotId(0), Request::WalkTo(Vec2::new(15.0, 0.0)));
        steps(&mut world, 300);
        world
    }

    #[test]
    fn a_walk_goes_around_a_robot_on_the_way_and_never_gives_up() {
        // D30 revised: P_give_up is GoTo's; only an obstacle at the spot blocks a deploy.
        let world = walk_through(false, 1000);
        assert_eq!(world.robots[RobotId(0)].program, Program::Finished(Reply::Walk(Walk::Arrived)));
        assert!((world.robots[RobotId(0)].position - Vec2::new(55.0, 50.0)).length() < 1e-9);
    }

    #[test]
    fn walk_gives_up_restores_the_first_reading_of_d30() {
        let world = walk_through(true, 1000);
        assert_eq!(world.robots[RobotId(0)].program, Program::Finished(Reply::Walk(Walk::GaveUp)));
    }

    #[test]
    fn a_walk_ends_after_its_longest_time() {
        let world = walk_through(false, 20); // 15 units at 0.2 a step take 75 steps
        assert_eq!(world.robots[RobotId(0)].program, Program::Finished(Reply::Walk(Walk::TooLong)));
        assert!((world.robots[RobotId(0)].position - Vec2::new(44.0, 50.0)).length() < 1e-9, "stopped after 20 steps");
    }

    #[test]
    fn a_panic_spiral_stops_at_the_first_deployed_beacon_or_gives_up() {
        let mut world = world_with(&scenario(), &[(50.0, 26.0), (90.0, 10.0)]); // 24 from the beacon
        world.robots[RobotId(0)].program = Program::Spiral(SpiralState::new(None));
        steps(&mut world, 1000);
        assert_eq!(world.robots[RobotId(0)].program, Program::Finished(Reply::Flag(true)));
        assert!(world.robots[RobotId(0)].position.distance(Vec2::new(50.0, 50.0)) <= 20.0, "stopped within range of the beacon");

        let mut nothing = scenario();
        nothing.world.panic_max_steps = 50;
        let mut world = world_with(&nothing, &[(50.0, 22.0), (90.0, 10.0)]);
        world.robots[RobotId(0)].program = Program::Spiral(SpiralState::new(None));
        steps(&mut world, 50);
        assert_eq!(world.robots[RobotId(0)].program, Program::Finished(Reply::Flag(false)));
    }
}


#[test]
fn taking_snapshots_does_not_change_the_run() {
    let mut scenario = validation();
    scenario.steps = 1600;
    let mut watched = Simulation::new(&scenario, 4).unwrap();
    let mut unwatched = Simulation::new(&scenario, 4).unwrap();
    let mut frames = 0;
    while !watched.finished() {
        watched.step();
        let snapshot = watched.world().snapshot();
        frames += snapshot.robots.released.iter().filter(|&&released| released).count();
    }
    unwatched.run_to_end();
    assert!(frames > 0);
    assert_eq!(watched.measurements(), unwatched.measurements(), "watching changed the run");
    let snapshot = watched.world().snapshot();
    let beacons = &snapshot.beacons;
    assert_eq!(beacons.id.len(), 28);
    assert_eq!(beacons.kind[0], 0, "beacon 0 is the nest");
    assert!((2..28).all(|b| beacons.place[b] == 0 && beacons.deployed[b]), "all 26 placed beacons stay deployed");
}

fn landmark(x: f64, y: f64) -> LandmarkSpec {
    LandmarkSpec { x, y, radius: 1.5, foraging: 0.0, ferrying: 0.0 }
}

/// D53: robots never enter a wall, and no survey sees a beacon behind one.
#[test]
fn walls_keep_robots_out_and_hide_the_beacons_behind_them() {
    let mut scenario = defaults();
    scenario.steps = 12_800;
    scenario.field.walls = vec![
        WallSpec { points: vec![(25.0, 75.0), (75.0, 25.0)], closed: false },
        WallSpec { points: vec![(70.0, 60.0), (85.0, 60.0), (85.0, 70.0), (70.0, 70.0)], closed: true },
    ];
    let mut sim = Simulation::new(&scenario, 4).unwrap();
    while !sim.finished() {
        sim.step();
        check_invariants(sim.world(), 160);
    }
    let mut world = sim.world().clone();
    let (mut seen, mut hidden) = (0, 0);
    let released: Vec<RobotId> = world.robots.ids().filter(|&i| world.robots[i].released).collect();
    for robot in released {
        let at = world.robots[robot].position;
        let mut sightings = Vec::new();
        world.look_around(robot, &mut sightings);
        for sighting in &sightings {
            assert!(world.walls.sight(at, world.beacons.get(sighting.beacon).position), "a beacon seen through a wall");
        }
        seen += sightings.len();
        let range = world.constants.beacons.range;
        let field = world.beacons.list.iter().filter(|b| b.place == Place::Field && b.position.distance(at) <= range);
        hidden += field.filter(|b| !world.walls.sight(at, b.position)).count();
    }
    assert!(seen > 0 && hidden > 0, "the test must see beacons and have some hidden ({seen} seen, {hidden} hidden)");
    assert!(sim.world().pellets_delivered > 0, "the swarm found its way round the wall");
}

/// D55: with a nest and a food source at each end of the field, robots deliver at both
/// nests and pick up at both food sources.
#[test]
fn several_nests_and_food_sources_each_serve() {
    let mut scenario = defaults();
    scenario.steps = 12_800;
    scenario.nests = Landmarks(vec![landmark(10.0, 10.0), landmark(90.0, 10.0)]);
    scenario.foods = Landmarks(vec![landmark(10.0, 90.0), landmark(90.0, 90.0)]);
    let mut sim = Simulation::new(&scenario, 5).unwrap();
    let (mut delivered, mut picked) = ([0u32; 2], [0u32; 2]);
    let nearest = |world: &World, robot: RobotId, ids: &[forage_core::BeaconId]| {
        ids.iter().position(|&id| world.within_reach(robot, id)).expect("a pellet changes hands at a landmark")
    };
    while !sim.finished() {
        let carrying: Vec<bool> = sim.world().robots.iter().map(|r| r.food).collect();
        sim.step();
        let world = sim.world();
        for ((robot, &had), now) in world.robots.ids().zip(&carrying).zip(world.robots.iter()) {
            match (had, now.food) {
                (true, false) => delivered[nearest(world, robot, &world.beacons.nests)] += 1,
                (false, true) => picked[nearest(world, robot, &world.beacons.foods)] += 1,
                _ => {}
            }
        }
        check_invariants(world, 160);
    }
    assert_eq!(u64::from(delivered.iter().sum::<u32>()), sim.world().pellets_delivered);
    assert!(delivered.iter().all(|&n| n > 0) && picked.iter().all(|&n| n > 0), "delivered {delivered:?}, picked {picked:?}");
    assert_eq!(sim.world().beacons.nests, [forage_core::BeaconId(0), forage_core::BeaconId(1)]);
}

/// D54: the food moves with its beacon, memory and all, pushes the robots it would cover
/// aside, and the swarm goes on delivering from its new place.
#[test]
fn a_food_source_that_moves_takes_its_beacon_along_and_is_found_again() {
    let mut scenario = defaults();
    scenario.steps = 25_600;
    scenario.events = vec![EventSpec::FoodMove { step: 12_800, food: 0, x: 90.0, y: 10.0 }];
    let mut sim = Simulation::new(&scenario, 6).unwrap();
    sim.advance(12_799);
    let food = sim.world().beacons.foods[0];
    let memory = sim.world().beacons.memory(food);
    let delivered_before = sim.world().pellets_delivered;
    assert!(delivered_before > 0, "the swarm should deliver by hour 4");
    sim.step();
    assert_eq!(sim.world().beacons.get(food).position, Vec2::new(90.0, 10.0));
    assert_eq!(sim.world().beacons.memory(food), memory, "its mote went with it");
    check_invariants(sim.world(), 160);
    let mut picked_at_new_place = 0;
    while !sim.finished() {
        let carrying: Vec<bool> = sim.world().robots.iter().map(|r| r.food).collect();
        sim.step();
        let world = sim.world();
        picked_at_new_place += carrying.iter().zip(world.robots.iter()).filter(|(&had, now)| !had && now.food).count();
    }
    assert!(picked_at_new_place > 0 && sim.world().pellets_delivered > delivered_before, "never found again");
}

/// D56: with mote-to-mote exchange, the food's reward runs down a line of deployed beacons
/// with no robot near them, one hop per broadcast, discounted by gamma at each hop; each
/// mote's budget caps its broadcasts. Without it the line stays at zero.
#[test]
fn exchange_runs_value_iteration_down_a_line_of_beacons() {
    let line = |period: u64, budget: u64| {
        let mut scenario = defaults();
        scenario.robots.count = 1;
        scenario.foods = Landmarks(vec![LandmarkSpec { foraging: 1.0, ..landmark(90.0, 90.0) }]);
        scenario.beacons.placed = (1..=4)
            .map(|k| PlacedBeacon { x: 90.0 - 15.0 * k as f64, y: 90.0, status: PlacedStatus::Deployed, foraging: 0.0, ferrying: 0.0 })
            .collect();
        scenario.exchange = ExchangeSpec { period, range: 20.0, loss: 0.0, budget };
        let mut sim = Simulation::new(&scenario, 7).unwrap();
        sim.advance(20);
        sim
    };
    let sim = line(1, 0);
    let world = sim.world();
    let foraging = |sim: &Simulation, k: u32| {
        let world = sim.world();
        world.beacons.memory(BeaconId(1 + k)).pheromones_at(world.step, &world.constants.beacon).foraging
    };
    let values: Vec<f64> = (1..=4).map(|k| foraging(&sim, k)).collect();
    assert!(values.iter().all(|&v| v > 0.0), "the reward reached every beacon: {values:?}");
    assert!(values.windows(2).all(|pair| pair[1] < pair[0]), "falling away from the food: {values:?}");
    // Hop k takes gamma of hop k - 1 once both have been heard, and both decay alike since.
    let gamma = world.constants.controller.gamma;
    for pair in values.windows(2) {
        assert!((pair[1] / pair[0] - gamma).abs() < 1e-9, "{values:?}");
    }
    // Every deployed mote broadcast every step: the nest is out of every beacon's range.
    assert_eq!(world.radio.mote_broadcasts, 20 * (2 + 4));
    assert!(world.radio.exchange_updates >= 4);
    let thrifty = line(1, 3);
    assert_eq!(thrifty.world().radio.mote_broadcasts, 3 * (2 + 4), "no mote broadcasts past its budget");
    let off = line(0, 0);
    assert!((1..=4).all(|k| foraging(&off, k) == 0.0));
    assert_eq!((off.world().radio.mote_broadcasts, off.world().radio.exchange_updates), (0, 0));
}
