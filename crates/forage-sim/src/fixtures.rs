//! Scenarios for tests, in Rust (cargo feature `fixtures`): the scenario files resolve
//! their derived defaults in Python, so Rust tests build the same scenarios here.

use crate::scenario::*;

/// The paper's simulation defaults (SPEC section 6), as Python resolves them, but with
/// every robot released together (the tests were written before D46 staggered them in
/// scenarios/defaults.toml).
pub fn defaults() -> Scenario {
    Scenario {
        name: "defaults".into(),
        steps: 38_400,
        measure_every: 800,
        field: FieldSpec { width: 100.0, height: 100.0 },
        nest: LandmarkSpec { x: 10.0, y: 10.0, radius: 1.5, foraging: 0.0, ferrying: 0.0 },
        food: LandmarkSpec { x: 90.0, y: 90.0, radius: 1.5, foraging: 0.0, ferrying: 0.0 },
        robots: RobotSpec {
            count: 100,
            radius: 0.5,
            forward_speed: 0.2,
            rotation_speed: 1.0,
            max_beacons_held: 1,
            release: Release::Together,
            start_spacing: 2.0,
        },
        beacons: BeaconSpec {
            total: 160,
            range: 20.0,
            interaction_distance: 2.0,
            decay: 0.99,
            disuse_period: 270,
            placed: vec![],
        },
        controller: ControllerSpec {
            reward: 1.0,
            gamma: 0.99,
            epsilon: 1e-9,
            explore_countdown: 1,
            deploy_fraction: 0.9,
            deploy_min_spacing: 0.1,
        },
        probabilities: ProbabilitySpec {
            p_follow: 0.9,
            p_explore: 0.05,
            p_acquire: 0.75,
            p_return: 0.5,
            p_deploy: 0.25,
            p_optimize: 0.0,
            p_remove: 0.0,
            p_give_up: 0.05,
            p_occlude: 0.01,
            p_unreliable: 0.0,
        },
        world: WorldSpec {
            sight_check_interval: 10,
            lost_sight_wait: 10,
            panic_max_steps: 1000,
            detour_distance: 1.0,
            arrive_on_beacon: true,
            occlusion_in_travel: false,
            occlusion_per_robot: true,
            walk_gives_up: false,
            walk_max_steps: 1000,
        },
        events: vec![],
    }
}

/// SPEC 5.1 with D15's 4 x 7 grid and its staircase trail.
pub fn validation() -> Scenario {
    let mut s = defaults();
    s.name = "validation".into();
    s.steps = 3200;
    s.field = FieldSpec { width: 65.0, height: 100.0 };
    let trail = [(0, 0), (0, 1), (1, 1), (1, 2), (2, 2), (2, 3), (3, 3), (3, 4), (3, 5), (3, 6)];
    let hops = trail.len() as i32 - 1;
    let at = |col: i32, row: i32| (7.0 + col as f64 * 43.0 / 3.0, 7.0 + row as f64 * 88.0 / 6.0);
    let gradient = |col, row| match trail.iter().position(|&p| p == (col, row)) {
        Some(k) => (0.99f64.powi(k as i32), 0.99f64.powi(hops - k as i32)),
        None => (0.0, 0.0),
    };
    s.food = LandmarkSpec { x: 7.0, y: 7.0, radius: 6.0, foraging: 1.0, ferrying: 0.99f64.powi(hops) };
    s.nest = LandmarkSpec { x: 50.0, y: 95.0, radius: 6.0, foraging: 0.99f64.powi(hops), ferrying: 1.0 };
    let mut placed = vec![];
    for row in 0..7 {
        for col in 0..4 {
            if (col, row) == (0, 0) || (col, row) == (3, 6) {
                continue;
            }
            let (x, y) = at(col, row);
            let (foraging, ferrying) = gradient(col, row);
            placed.push(PlacedBeacon { x, y, status: PlacedStatus::Deployed, foraging, ferrying });
        }
    }
    s.beacons = BeaconSpec { total: 26, range: 15.0, interaction_distance: 2.0, decay: 0.99, disuse_period: 203, placed };
    s.robots = RobotSpec { count: 8, radius: 2.0, release: Release::Staggered, ..s.robots };
    s.probabilities = ProbabilitySpec {
        p_follow: 0.95,
        p_explore: 0.05,
        p_acquire: 0.0,
        p_return: 0.0,
        p_deploy: 0.0,
        p_optimize: 0.0,
        p_remove: 0.0,
        p_give_up: 0.5,
        p_occlude: 0.25,
        p_unreliable: 0.0,
    };
    s.world.detour_distance = 4.0;
    s
}
