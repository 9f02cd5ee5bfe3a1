//! The spatial index at fixed density: the cost of one collision query (broad phase plus
//! exact test) should not grow with the number of robots. `cargo bench -p forage-sim`.
//!
//! Robots are spread uniformly at the density of the paper's defaults (100 robots per
//! 100 x 100), with the grid cell the world uses for them (two radii plus one step).

use std::hint::black_box;
use std::time::Instant;

use forage_core::{rng_stream, Vec2};
use forage_sim::grid::Grid;
use rand::Rng;

fn main() {
    println!("| robots | field side | ns per query (grid) | ns per query (brute force) |");
    println!("| ---: | ---: | ---: | ---: |");
    for robots in [100usize, 400, 1600, 6400, 25_600] {
        let side = 100.0 * (robots as f64 / 100.0).sqrt();
        let mut rng = rng_stream(7, 0);
        let positions: Vec<Vec2> =
            (0..robots).map(|_| Vec2::new(rng.random::<f64>() * side, rng.random::<f64>() * side)).collect();
        let reach = 2.0 * 0.5 + 0.2;
        let mut grid = Grid::new(side, side, reach);
        for (i, &p) in positions.iter().enumerate() {
            grid.insert(i as u32, p);
        }
        let queries = 2_000_000usize;
        let started = Instant::now();
        let mut hits = 0usize;
        for q in 0..queries {
            let center = positions[q % robots];
            grid.for_each_near(center, reach, |_, at| {
                hits += usize::from(at.distance(center) <= reach);
            });
        }
        let grid_ns = started.elapsed().as_nanos() as f64 / queries as f64;
        let brute_queries = (queries / robots).max(100);
        let started = Instant::now();
        for q in 0..brute_queries {
            let center = positions[q % robots];
            hits += positions.iter().filter(|p| p.distance(center) <= reach).count();
        }
        let brute_ns = started.elapsed().as_nanos() as f64 / brute_queries as f64;
        black_box(hits);
        println!("| {robots} | {side:.0} | {grid_ns:.0} | {brute_ns:.0} |");
    }
}
