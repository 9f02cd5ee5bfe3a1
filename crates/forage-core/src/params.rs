//! The controller's parameters, grouped by concern (SPEC sections 3 and 5).

/// Everything the controller needs to know, fixed for a run.
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerParams {
    /// REWARD (D17).
    pub reward: f64,
    /// gamma of Equation 1 (D6).
    pub gamma: f64,
    /// Foraging and ferrying values below this become 0.
    pub epsilon: f64,
    /// Beacons within this distance of each other are connected.
    pub beacon_range: f64,
    /// How many beacons a robot can carry at once.
    pub max_beacons_held: u32,
    /// P_follow.
    pub p_follow: f64,
    pub explore: ExploreParams,
    pub acquire: AcquireParams,
    pub deploy: DeployParams,
    /// P_optimize.
    pub p_optimize: f64,
    /// P_remove.
    pub p_remove: f64,
}

/// Random walks through the graph.
#[derive(Clone, Debug, PartialEq)]
pub struct ExploreParams {
    /// P_explore.
    pub p_explore: f64,
    /// EXPLORE_COUNTDOWN: beacon hops per random walk (D16).
    pub countdown: u32,
}

/// Taking beacons and giving them back.
#[derive(Clone, Debug, PartialEq)]
pub struct AcquireParams {
    /// P_acquire.
    pub p_acquire: f64,
    /// P_return: give a carried beacon back at the nest when arriving with food.
    pub p_return: f64,
}

/// Deploying beacons.
#[derive(Clone, Debug, PartialEq)]
pub struct DeployParams {
    /// P_deploy.
    pub p_deploy: f64,
    /// Deploy distance as a fraction of beacon range (D11).
    pub fraction: f64,
    /// A newly seen beacon within this fraction of range of the spot fails it (D12).
    pub min_spacing: f64,
}
