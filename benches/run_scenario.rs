//! One run of a scenario file to its end, timed, for counting with `perf stat` or valgrind
//! (benches/RESULTS.md):
//!
//!     cargo build --release -p forage-sim --example run_scenario
//!     perf stat -e instructions:u,cycles:u taskset -c 1 target/release/examples/run_scenario \
//!         benches/scenarios/scaling-25600.json [SEED [STEPS]]
//!
//! The seed is 3 unless given, as in the benches; STEPS cuts the run short.

use std::process::ExitCode;
use std::time::Instant;

use forage_sim::{Scenario, Simulation};

fn main() -> ExitCode {
    match run(&std::env::args().skip(1).collect::<Vec<_>>()) {
        Ok(summary) => {
            println!("{summary}");
            ExitCode::SUCCESS
        }
        Err(why) => {
            eprintln!("run_scenario: {why}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: &[String]) -> Result<String, String> {
    let (path, seed, steps) = match args {
        [path] => (path, "3", None),
        [path, seed] => (path, seed.as_str(), None),
        [path, seed, steps] => (path, seed.as_str(), Some(steps)),
        _ => return Err("usage: run_scenario SCENARIO.json [SEED [STEPS]]".into()),
    };
    let seed: u64 = seed.parse().map_err(|_| format!("SEED {seed:?}: not a whole number from 0 to 2**64 - 1"))?;
    let text = std::fs::read_to_string(path).map_err(|e| format!("{path}: {e}"))?;
    let mut scenario: Scenario = serde_json::from_str(&text).map_err(|e| format!("{path}: {e}"))?;
    if let Some(steps) = steps {
        scenario.steps = steps.parse().map_err(|_| format!("STEPS {steps:?}: not a whole number"))?;
    }
    let start = Instant::now();
    let mut simulation = Simulation::new(&scenario, seed).map_err(|e| format!("{path}: {e}"))?;
    simulation.run_to_end();
    let seconds = start.elapsed().as_secs_f64();
    let robot_steps = f64::from(scenario.robots.count) * scenario.steps as f64;
    let pellets = simulation.measurements().last().map_or(0, |m| m.pellets_delivered);
    Ok(format!(
        "{path}, seed {seed}: {} robots, {} steps, {seconds:.3} s with setup, {:.0} ns per robot-step, {pellets} pellets",
        scenario.robots.count,
        scenario.steps,
        seconds * 1e9 / robot_steps.max(1.0)
    ))
}
