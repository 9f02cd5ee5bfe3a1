//! Whole runs, setup included, of the scenarios `beaconforage bench` times:
//! `cargo bench -p forage-sim --bench whole_run`. Throughput is in robot-steps.
//!
//! The scenarios are the resolved TOML files (`benches/scenarios/*.json`, written by
//! `Scenario.to_core()`; a test keeps them equal to `scenarios/`), so a Rust run here is
//! the run `beaconforage run` makes, measurement for measurement.

use divan::counter::ItemsCount;
use divan::Bencher;
use forage_sim::{Scenario, Simulation};

fn main() {
    divan::main();
}

/// A scenario of `benches/scenarios/`, by file stem.
fn scenario(name: &str) -> Scenario {
    let path = format!("{}/../../benches/scenarios/{name}.json", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// `beaconforage run <scenario> --seed <seed>`, in process.
#[divan::bench(args = [("defaults", 3), ("validation", 1), ("validation-64", 1)], sample_count = 5, sample_size = 1)]
fn run(bencher: Bencher, (name, seed): (&str, u64)) {
    let scenario = scenario(name);
    bencher.counter(ItemsCount::new(u64::from(scenario.robots.count) * scenario.steps)).bench(|| {
        let mut simulation = Simulation::new(&scenario, seed).expect("the scenario sets up");
        simulation.run_to_end();
        simulation.measurements().last().map(|m| m.pellets_delivered)
    });
}

/// The defaults' density on a growing field (`beaconforage bench`'s scaling rows), every
/// robot out from the start: the cost per robot-step should stay flat.
#[divan::bench(args = ["scaling-100", "scaling-400", "scaling-1600", "scaling-6400"], sample_count = 3, sample_size = 1)]
fn scaling(bencher: Bencher, name: &str) {
    let scenario = scenario(name);
    bencher.counter(ItemsCount::new(u64::from(scenario.robots.count) * scenario.steps)).bench(|| {
        let mut simulation = Simulation::new(&scenario, 3).expect("the scenario sets up");
        simulation.run_to_end();
        simulation.measurements().last().map(|m| m.pellets_delivered)
    });
}

/// Setting a run up and its first step (the release of every robot): the world, the
/// start places, the controllers. It should cost in proportion to the robots.
#[divan::bench(args = ["defaults", "validation", "scaling-100", "scaling-1600", "scaling-25600"], sample_count = 5, sample_size = 1)]
fn setup(bencher: Bencher, name: &str) {
    let scenario = scenario(name);
    bencher.counter(ItemsCount::new(scenario.robots.count)).bench(|| {
        let mut simulation = Simulation::new(&scenario, 3).expect("the scenario sets up");
        simulation.advance(1);
        simulation
    });
}
