//! A uniform grid over the field: the broad phase of every "what is near this point"
//! question (collisions, occlusion, surveys).
//!
//! Broad phase: the cells overlapping the query disk's bounding box; exact phase: the
//! caller's distance test. Cell size is chosen per use by the world (see `World::new`):
//! at least the usual query radius, so a query touches 3 x 3 cells and the cost of a
//! query does not grow with the number of items at fixed density. Cells keep their
//! capacity, so moving items allocates nothing once the run has warmed up.

use forage_core::Vec2;

/// Items (robot or beacon indices) bucketed by position.
#[derive(Clone, Debug)]
pub struct Grid {
    cell_size: f64,
    columns: usize,
    rows: usize,
    cells: Vec<Vec<u32>>,
}

impl Grid {
    /// An empty grid covering `width` x `height` with square cells of `cell_size`.
    pub fn new(width: f64, height: f64, cell_size: f64) -> Self {
        let columns = ((width / cell_size).ceil() as usize).max(1);
        let rows = ((height / cell_size).ceil() as usize).max(1);
        Grid { cell_size, columns, rows, cells: vec![Vec::new(); columns * rows] }
    }

    fn coordinate(&self, value: f64, count: usize) -> usize {
        // Truncation is floor for positive values, and needs no libm call.
        let cell = value / self.cell_size;
        if cell <= 0.0 { 0 } else { (cell as usize).min(count - 1) }
    }

    /// The cell holding `position` (positions outside the field clamp to the border).
    pub fn cell_of(&self, position: Vec2) -> usize {
        self.coordinate(position.y, self.rows) * self.columns + self.coordinate(position.x, self.columns)
    }

    /// Add `item` at `position`.
    pub fn insert(&mut self, item: u32, position: Vec2) {
        let cell = self.cell_of(position);
        self.cells[cell].push(item);
    }

    /// Remove `item`, which was inserted at `position`.
    pub fn remove(&mut self, item: u32, position: Vec2) {
        let index = self.cell_of(position);
        let cell = &mut self.cells[index];
        let slot = cell.iter().position(|&i| i == item).expect("grid item removed from a cell it is not in");
        cell.swap_remove(slot);
    }

    /// Move `item` from `from` to `to`; a no-op when the cell does not change.
    pub fn relocate(&mut self, item: u32, from: Vec2, to: Vec2) {
        if self.cell_of(from) != self.cell_of(to) {
            self.remove(item, from);
            self.insert(item, to);
        }
    }

    /// Call `visit` for every item in a cell overlapping the disk (`center`, `radius`):
    /// a superset of the items within `radius`, in a fixed order.
    pub fn for_each_near(&self, center: Vec2, radius: f64, mut visit: impl FnMut(u32)) {
        let (x0, x1) = (self.coordinate(center.x - radius, self.columns), self.coordinate(center.x + radius, self.columns));
        let (y0, y1) = (self.coordinate(center.y - radius, self.rows), self.coordinate(center.y + radius, self.rows));
        for row in y0..=y1 {
            for cell in &self.cells[row * self.columns + x0..=row * self.columns + x1] {
                cell.iter().for_each(|&item| visit(item));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// The grid's broad phase never misses an item that brute force finds.
        #[test]
        fn grid_query_finds_everything_brute_force_finds(
            points in prop::collection::vec((0.0f64..100.0, 0.0f64..60.0), 1..80),
            moves in prop::collection::vec((0usize..80, 0.0f64..100.0, 0.0f64..60.0), 0..40),
            center in (-5.0f64..105.0, -5.0f64..65.0),
            radius in 0.0f64..30.0,
            cell_size in 0.5f64..25.0,
        ) {
            let mut positions: Vec<Vec2> = points.iter().map(|&(x, y)| Vec2::new(x, y)).collect();
            let mut grid = Grid::new(100.0, 60.0, cell_size);
            for (i, &p) in positions.iter().enumerate() {
                grid.insert(i as u32, p);
            }
            for &(i, x, y) in &moves {
                let i = i % positions.len();
                let to = Vec2::new(x, y);
                grid.relocate(i as u32, positions[i], to);
                positions[i] = to;
            }
            let center = Vec2::new(center.0, center.1);
            let mut found = Vec::new();
            grid.for_each_near(center, radius, |i| found.push(i));
            let mut within: Vec<u32> = (0..positions.len() as u32)
                .filter(|&i| positions[i as usize].distance(center) <= radius)
                .collect();
            within.retain(|i| !found.contains(i));
            prop_assert!(within.is_empty(), "grid missed items {:?}", within);
            found.sort();
            found.dedup();
            prop_assert_eq!(found.len(), {
                let mut all = Vec::new();
                grid.for_each_near(center, radius, |i| all.push(i));
                all.len()
            }, "an item is listed twice");
        }
    }
}
