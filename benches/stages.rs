//! The hot stages of a step, one at a time, on a warm world: the defaults (seed 3) after
//! 8,000 steps, when all 100 robots are out and the trail is built.
//! `cargo bench -p forage-sim --bench stages`. Throughput is in robots (one stage of one
//! step of every robot); each sample starts from a fresh copy of the warm world.

use divan::counter::ItemsCount;
use divan::Bencher;
use forage_sim::motion::{advance_programs, move_robot};
use forage_sim::sensing::check_sight;
use forage_sim::{Scenario, Simulation, World};

fn main() {
    divan::main();
}

fn warm_world() -> World {
    let path = format!("{}/../../benches/scenarios/defaults.json", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let scenario: Scenario = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"));
    let mut simulation = Simulation::new(&scenario, 3).expect("the defaults set up");
    simulation.advance(8_000);
    simulation.world().clone()
}

/// Stage 3 of a step: every robot's motor program advances (motion and collisions).
#[divan::bench]
fn advance_programs_stage(bencher: Bencher) {
    let world = warm_world();
    bencher
        .counter(ItemsCount::new(world.robots.len()))
        .with_inputs(|| world.clone())
        .bench_local_refs(advance_programs);
}

/// Stage 4: travel sight checks and panic searches.
#[divan::bench]
fn check_sight_stage(bencher: Bencher) {
    let world = warm_world();
    bencher.counter(ItemsCount::new(world.robots.len())).with_inputs(|| world.clone()).bench_local_refs(check_sight);
}

/// The collision sweep alone: every robot moves one step straight ahead.
#[divan::bench]
fn move_every_robot_ahead(bencher: Bencher) {
    let world = warm_world();
    bencher.counter(ItemsCount::new(world.robots.len())).with_inputs(|| world.clone()).bench_local_refs(|world| {
        for i in world.robots.ids() {
            let step = world.robots[i].heading * world.constants.robots.forward_speed;
            move_robot(world, i, step, true);
        }
    });
}
