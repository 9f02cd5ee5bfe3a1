//! The robot runtime as a program: `forage-robot CONFIG.json`, the resolved `robot.toml`
//! that `beaconforage robot --config robot.toml` validates and hands over (docs/robot.md).
//! Ctrl-C (or SIGTERM) stops the robot: the motors stop and the telemetry log is complete.

use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use forage_robot::config::RobotConfig;

fn main() -> ExitCode {
    let Some(path) = std::env::args().nth(1) else {
        eprintln!("usage: forage-robot CONFIG.json (beaconforage robot --config robot.toml writes it)");
        return ExitCode::from(2);
    };
    let config: RobotConfig = match std::fs::read_to_string(&path)
        .map_err(|e| e.to_string())
        .and_then(|text| serde_json::from_str(&text).map_err(|e| e.to_string()))
    {
        Ok(config) => config,
        Err(error) => {
            eprintln!("forage-robot: {path}: {error}");
            return ExitCode::from(2);
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    if let Err(error) = ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst)) {
        eprintln!("forage-robot: cannot catch Ctrl-C: {error}");
        return ExitCode::FAILURE;
    }
    match forage_robot::runtime::run(&config, &stop) {
        Ok(summary) => {
            let radio = match summary.link {
                Some(link) => format!("{} exchanges with motes ({} unanswered)", link.exchanges, link.no_replies),
                None => "the radio was still busy when the robot stopped".to_string(),
            };
            println!(
                "{}: {:.1} s, {} control periods ({} more than a period late), {} loop iterations, {} pellets delivered, {radio}",
                config.name,
                summary.seconds,
                summary.periods,
                summary.overruns,
                summary.loop_iterations,
                summary.pellets_delivered,
            );
            ExitCode::SUCCESS
        }
        Err(error) => {
            eprintln!("forage-robot: {}: {error}", config.name);
            ExitCode::FAILURE
        }
    }
}
