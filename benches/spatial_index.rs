//! The spatial index at fixed density: the cost of one collision query (broad phase plus
//! exact test) should not grow with the number of robots.
//! `cargo bench -p forage-sim --bench spatial_index`. One iteration is one query, so
//! divan's time is the time per query; the argument is the number of robots.
//!
//! Robots are spread uniformly at the density of the paper's defaults (100 robots per
//! 100 x 100, so a field of side 100, 200, 400, 800 and 1,600), with the grid cell the world
//! uses for them (two radii plus one step). Successive queries are centred on successive
//! robots, round the swarm.

use divan::Bencher;
use forage_core::{rng_stream, Vec2};
use forage_sim::grid::Grid;
use rand::Rng;

fn main() {
    divan::main();
}

/// The swarm sizes, each on a field of the defaults' density.
const ROBOTS: [usize; 5] = [100, 400, 1600, 6400, 25_600];

/// A collision's reach: two radii of 0.5 plus one step of 0.2, and the grid's cell.
const REACH: f64 = 2.0 * 0.5 + 0.2;

/// `robots` positions spread uniformly on a square field of the defaults' density.
fn swarm(robots: usize) -> (f64, Vec<Vec2>) {
    let side = 100.0 * (robots as f64 / 100.0).sqrt();
    let mut rng = rng_stream(7, 0);
    let positions = (0..robots).map(|_| Vec2::new(rng.random::<f64>() * side, rng.random::<f64>() * side)).collect();
    (side, positions)
}

/// One query on the robot grid: its broad phase, then the exact distance test of every
/// robot it visits.
#[divan::bench(args = ROBOTS)]
fn grid(bencher: Bencher, robots: usize) {
    let (side, positions) = swarm(robots);
    let mut grid = Grid::new(side, side, REACH);
    for (i, &p) in positions.iter().enumerate() {
        grid.insert(i as u32, p);
    }
    let mut next = 0;
    bencher.bench_local(|| {
        let center = positions[next];
        next = (next + 1) % robots;
        let mut hits = 0usize;
        grid.for_each_near(center, REACH, |_, at| hits += usize::from(at.distance(center) <= REACH));
        hits
    });
}

/// The baseline: the same query as a distance test against every robot.
#[divan::bench(args = ROBOTS)]
fn brute_force(bencher: Bencher, robots: usize) {
    let (_, positions) = swarm(robots);
    let mut next = 0;
    bencher.bench_local(|| {
        let center = positions[next];
        next = (next + 1) % robots;
        positions.iter().filter(|p| p.distance(center) <= REACH).count()
    });
}
