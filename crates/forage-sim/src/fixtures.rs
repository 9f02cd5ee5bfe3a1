//! Scenarios for tests, in Rust (cargo feature `fixtures`): the paper's scenario files as
//! Python resolves them, checked in as `benches/scenarios/*.json` (a Python test keeps them
//! equal to `scenarios/`), so Rust tests run the very scenarios the command line runs.

use crate::scenario::{Release, Scenario};

fn resolved(json: &str) -> Scenario {
    serde_json::from_str(json).expect("a resolved scenario of benches/scenarios")
}

/// The paper's simulation defaults (SPEC section 5, the paper's section 6;
/// `scenarios/defaults.toml`), but with every robot released together: most tests want
/// every robot in the field at once.
pub fn defaults() -> Scenario {
    let mut scenario = resolved(include_str!("../../../benches/scenarios/defaults.json"));
    scenario.robots.release = Release::Together;
    scenario
}

/// The validation of SPEC section 5 (the paper's 5.1), with D15's 4 x 7 grid and its
/// staircase trail (`scenarios/validation.toml`).
pub fn validation() -> Scenario {
    resolved(include_str!("../../../benches/scenarios/validation.json"))
}
