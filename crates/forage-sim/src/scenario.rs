//! The scenario: everything a run needs besides its seed, as one typed value.
//!
//! Python (`beaconforage.scenario`) loads the TOML file, validates it, fills in every
//! default and derived value, and hands this struct over fully specified: no field here
//! has a default, so a missing or misspelt key is an error at the boundary, never a
//! silent default inside the model.

use forage_core::{AcquireParams, ControllerParams, DeployParams, ExploreParams};
use serde::{Deserialize, Serialize};

/// One run's full description; with a seed it determines the run completely.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// A short name, used in reports.
    pub name: String,
    /// Number of timesteps to simulate.
    pub steps: u64,
    /// Measurement interval in steps (800 = 15 minutes of robot time).
    pub measure_every: u64,
    pub field: FieldSpec,
    /// The nests: the paper's one (`[nest]`), or several (`[[nest]]`).
    #[serde(rename = "nest")]
    pub nests: Landmarks,
    /// The food sources, likewise (`[food]` or `[[food]]`).
    #[serde(rename = "food")]
    pub foods: Landmarks,
    pub robots: RobotSpec,
    pub beacons: BeaconSpec,
    pub controller: ControllerSpec,
    pub probabilities: ProbabilitySpec,
    pub world: WorldSpec,
    /// Mote-to-mote exchange (beyond the paper; off in its scenarios).
    pub exchange: ExchangeSpec,
    /// Scheduled events, applied at their step (SPEC section 5, strip removal).
    pub events: Vec<EventSpec>,
}

/// The rectangular field; walls run along its border, and any others inside it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldSpec {
    pub width: f64,
    pub height: f64,
    /// Walls inside the field (none in the paper's).
    pub walls: Vec<WallSpec>,
    /// The walls inside the field hide what lies behind them (D53).
    pub walls_block_sight: bool,
}

/// A wall: a polyline through `points`; `closed`, a solid polygon.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallSpec {
    pub points: Vec<(f64, f64)>,
    pub closed: bool,
}

/// The nest or the food source: an immobile disk that is also a beacon (D20).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LandmarkSpec {
    pub x: f64,
    pub y: f64,
    pub radius: f64,
    /// Initial FORAGING pheromone of the landmark's beacon.
    pub foraging: f64,
    /// Initial FERRYING pheromone of the landmark's beacon.
    pub ferrying: f64,
}

/// One landmark or several of a kind, written as the scenario writes them: one as a table,
/// several as a list, so that the paper's scenarios read (and hash) as they always did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "OneOrMany", into = "OneOrMany")]
pub struct Landmarks(pub Vec<LandmarkSpec>);

#[derive(Clone, Serialize, Deserialize)]
#[serde(untagged)]
enum OneOrMany {
    One(LandmarkSpec),
    Many(Vec<LandmarkSpec>),
}

impl From<OneOrMany> for Landmarks {
    fn from(written: OneOrMany) -> Landmarks {
        match written {
            OneOrMany::One(landmark) => Landmarks(vec![landmark]),
            OneOrMany::Many(landmarks) => Landmarks(landmarks),
        }
    }
}

impl From<Landmarks> for OneOrMany {
    fn from(Landmarks(mut landmarks): Landmarks) -> OneOrMany {
        if landmarks.len() == 1 {
            OneOrMany::One(landmarks.remove(0))
        } else {
            OneOrMany::Many(landmarks)
        }
    }
}

impl Landmarks {
    /// The first (the only one, in the paper's scenarios).
    pub fn first(&self) -> &LandmarkSpec {
        &self.0[0]
    }

    pub fn iter(&self) -> std::slice::Iter<'_, LandmarkSpec> {
        self.0.iter()
    }
}

/// How robots enter the field.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Release {
    /// All robots stand around the nest at step 0.
    Together,
    /// One at a time, each when the previous is half-way through its first survey.
    Staggered,
}

/// The robots: disks with differential drive.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSpec {
    pub count: u32,
    pub radius: f64,
    /// Units per step.
    pub forward_speed: f64,
    /// Radians per step.
    pub rotation_speed: f64,
    pub max_beacons_held: u32,
    pub release: Release,
    /// Distance between start places around the nest, in robot diameters (D29).
    pub start_spacing: f64,
}

/// Status of a beacon placed by the experimenter.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlacedStatus {
    Deployed,
    Inactive,
}

/// A beacon the experimenter put in the field before the run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlacedBeacon {
    pub x: f64,
    pub y: f64,
    pub status: PlacedStatus,
    pub foraging: f64,
    pub ferrying: f64,
}

/// The beacon supply and the beacons' own behaviour.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BeaconSpec {
    /// Regular beacons in all (nest and food not counted); those not placed start in
    /// the nest's dispenser.
    pub total: u32,
    /// Distance within which a robot sees a beacon and beacons count as connected.
    pub range: f64,
    /// Distance within which a robot can interact with a beacon (from its edge).
    pub interaction_distance: f64,
    /// Per-step pheromone decay factor (D1).
    pub decay: f64,
    /// Steps without an update after which a beacon reports itself disused (D22).
    pub disuse_period: u64,
    pub placed: Vec<PlacedBeacon>,
}

/// The controller's constants (SPEC sections 3 and 5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSpec {
    /// REWARD (D17).
    pub reward: f64,
    /// gamma of Equation 1 (D6).
    pub gamma: f64,
    /// Foraging and ferrying values below this become 0.
    pub epsilon: f64,
    /// EXPLORE_COUNTDOWN (D16).
    pub explore_countdown: u32,
    /// Deploy distance as a fraction of beacon range (D11).
    pub deploy_fraction: f64,
    /// A newly seen beacon this close to the deploy spot (fraction of range) fails it (D12).
    pub deploy_min_spacing: f64,
}

impl ControllerSpec {
    /// The controller's parameters: these constants with the controller's `probabilities`,
    /// the beacon range and what a gripper holds. The simulation and the robot runtime
    /// (crates/forage-robot) both take them from here.
    pub fn params(&self, probabilities: &ProbabilitySpec, beacon_range: f64, max_beacons_held: u32) -> ControllerParams {
        let p = probabilities;
        ControllerParams {
            reward: self.reward,
            gamma: self.gamma,
            epsilon: self.epsilon,
            beacon_range,
            max_beacons_held,
            p_follow: p.p_follow,
            explore: ExploreParams { p_explore: p.p_explore, countdown: self.explore_countdown },
            acquire: AcquireParams { p_acquire: p.p_acquire, p_return: p.p_return },
            deploy: DeployParams { p_deploy: p.p_deploy, fraction: self.deploy_fraction, min_spacing: self.deploy_min_spacing },
            p_optimize: p.p_optimize,
            p_remove: p.p_remove,
        }
    }
}

/// Every probability of the paper, controller and simulated realities alike.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProbabilitySpec {
    pub p_follow: f64,
    pub p_explore: f64,
    pub p_acquire: f64,
    pub p_return: f64,
    pub p_deploy: f64,
    pub p_optimize: f64,
    pub p_remove: f64,
    pub p_give_up: f64,
    pub p_occlude: f64,
    pub p_unreliable: f64,
}

/// How the simulated bodies behave where the paper leaves it to the simulator.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldSpec {
    /// Steps between sight checks of a travel target (D21).
    pub sight_check_interval: u64,
    /// Steps a robot waits for a lost target to reappear (D9, D21).
    pub lost_sight_wait: u64,
    /// Steps after which a panic spiral gives up (D13).
    pub panic_max_steps: u64,
    /// Distance driven sideways to go around a robot after a bump (D25).
    pub detour_distance: f64,
    /// GoTo ends on a regular beacon, not at interaction distance from it (D28).
    pub arrive_on_beacon: bool,
    /// D21's first reading: a travelling robot's sight checks draw occlusion and
    /// unreliability again (the revised D21 checks only that the target is still there).
    pub occlusion_in_travel: bool,
    /// D14: each robot next to a beacon hides it with P_occlude; false: one draw per
    /// look, when any robot is next to it.
    pub occlusion_per_robot: bool,
    /// D30's first reading: a walk (deploy, MoveBeacon's carry) ends when the robot gives
    /// up after a bump (P_give_up), as GoTo does.
    pub walk_gives_up: bool,
    /// Steps after which a walk that has not arrived ends (D51).
    pub walk_max_steps: u64,
}

/// Mote-to-mote exchange (D56, the paper's future work): deployed beacons broadcast their
/// pheromones to the deployed beacons in radio range, which take Equation 1 from them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExchangeSpec {
    /// Steps between two broadcasts of one mote, its rate; 0 for none (the paper's).
    pub period: u64,
    /// How far a mote's broadcast carries (from a landmark's edge, as sight does, D20).
    pub range: f64,
    /// Probability that a mote in range misses a broadcast.
    pub loss: f64,
    /// Broadcasts a mote can afford in a run, its battery: its cost; 0 for no limit.
    pub budget: u64,
}

/// An event scheduled at a step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum EventSpec {
    /// Remove every beacon in a vertical strip centred on the field (D19), and push the
    /// robots inside it to its nearer border.
    StripRemoval { step: u64, width: f64 },
    /// The food source `food` (its index among the scenario's foods) is carried to
    /// (`x`, `y`): its beacon goes with it, memory and all, and robots in its way are
    /// pushed aside (D54).
    FoodMove { step: u64, food: u32, x: f64, y: f64 },
}

impl EventSpec {
    /// The step at whose end the event is applied.
    pub fn step(&self) -> u64 {
        match *self {
            EventSpec::StripRemoval { step, .. } => step,
            EventSpec::FoodMove { step, .. } => step,
        }
    }
}

/// What a fork may change (D52), with every key of the `world` table: what the world
/// decides from step to step. The controllers' parameters live in their suspended
/// coroutines, and the rest is fixed when the run is set up.
pub const FORKABLE: [&str; 6] =
    ["name", "steps", "events", "probabilities.p_give_up", "probabilities.p_occlude", "probabilities.p_unreliable"];

/// Why a run under `in_force`, at step `at`, cannot go on under `fork`: the first key
/// (dotted, in key order) that may not change, its new value and why; `None` if it can.
/// Events up to `at` have happened and must stay; `steps` must lie after `at`.
pub fn fork_refusal(in_force: &Scenario, fork: &Scenario, at: u64) -> Option<String> {
    let (old, new) = (dotted(in_force), dotted(fork));
    for (key, value) in &new {
        if old.get(key) == Some(value) || FORKABLE.contains(&key.as_str()) || key.starts_with("world.") {
            continue;
        }
        let why = if key.starts_with("controller.") || key.starts_with("probabilities.") {
            "the controllers' parameters live in their suspended coroutines and cannot change during a run"
        } else {
            "it is fixed when the run is set up"
        };
        return Some(format!("{key} = {value}: a fork cannot change it ({why}); start a new run instead"));
    }
    let happened = |scenario: &Scenario| scenario.events.iter().filter(|e| e.step() <= at).cloned().collect::<Vec<_>>();
    let (past, kept) = (happened(in_force), happened(fork));
    if past != kept {
        let json = |events: &[EventSpec]| serde_json::to_string(events).expect("events serialize");
        return Some(format!(
            "events = {}: the events up to step {at} have happened already ({}); a fork changes only later ones",
            json(&kept),
            json(&past)
        ));
    }
    if fork.steps <= at {
        return Some(format!("steps = {}: the fork is at step {at} already", fork.steps));
    }
    if at == in_force.steps && at % in_force.measure_every != 0 {
        return Some(format!(
            "steps = {}: the run ended at step {at} with a short last measurement window (measure_every = {}); \
             a longer fork would keep that row in its middle",
            fork.steps, in_force.measure_every
        ));
    }
    None
}

/// A scenario's values by dotted key, in key order (lists, such as events, as one value).
fn dotted(scenario: &Scenario) -> std::collections::BTreeMap<String, serde_json::Value> {
    fn walk(prefix: &str, value: serde_json::Value, into: &mut std::collections::BTreeMap<String, serde_json::Value>) {
        match value {
            serde_json::Value::Object(table) => {
                for (key, value) in table {
                    walk(&format!("{prefix}{key}."), value, into);
                }
            }
            leaf => {
                into.insert(prefix.trim_end_matches('.').to_string(), leaf);
            }
        }
    }
    let mut flat = std::collections::BTreeMap::new();
    walk("", serde_json::to_value(scenario).expect("a scenario serializes"), &mut flat);
    flat
}
