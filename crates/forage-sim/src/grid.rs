//! A uniform grid over the field: the broad phase of every "what is near this point"
//! question (collisions, occlusion, surveys).
//!
//! Broad phase: the cells overlapping the query disk's bounding box; exact phase: the
//! caller's distance test. Cell size is chosen per use by the world (see `World::new`):
//! at least the usual query radius, so a query touches 3 x 3 cells and the cost of a
//! query does not grow with the number of items at fixed density. Cells keep their
//! capacity, so moving items allocates nothing once the run has warmed up.

use core::convert::Infallible;
use core::ops::ControlFlow;

use forage_core::Vec2;
use smallvec::SmallVec;

/// An item's cell while it is not in the grid.
const ABSENT: u32 = u32::MAX;

/// A cell's size: three in a row, 8-aligned, span two cache lines at most, as
/// `Grid::prefetch_around` asks for them.
const CELL_BYTES: usize = core::mem::size_of::<SmallVec<[u32; 4]>>();
const _: () = assert!(3 * CELL_BYTES <= 64 + 8, "three cells span more than two cache lines");

/// Cells beyond this many bytes are asked for ahead of a query (`Grid::prefetch_around`):
/// the L2 cache of many x86 cores (the build machine's EPYC has 1 MiB). Smaller cells stay
/// in the cache, and the hint would cost the defaults run 2% of its instructions for
/// nothing (benches/RESULTS.md).
const PREFETCH_FROM_BYTES: usize = 512 * 1024;

/// Items (robot or beacon indices) bucketed by position.
///
/// A query visits items in cell order (row by row), and within a cell in the order
/// insertions and removals left them: collision sweeps break ties by that order, so the
/// bookkeeping below must keep it. A bitmap of occupied cells lets a query skip empty cells
/// without touching their lists; a cell holds its first four items inline (four robots
/// fill a cell of two radii and a step) and a query reads positions from one dense array,
/// so it chases no pointers. Each item's cell is kept so that moving it needs one cell
/// lookup, not two.
#[derive(Clone, Debug)]
pub struct Grid {
    cell_size: f64,
    columns: usize,
    /// The last column and row, as floats: what a coordinate is clamped to.
    last_column: f64,
    last_row: f64,
    cells: Vec<SmallVec<[u32; 4]>>,
    /// One bit per cell, set while the cell holds an item; `words_per_row` words a row.
    occupied: Vec<u64>,
    words_per_row: usize,
    /// The cell each item is in, or `ABSENT`, by item.
    home: Vec<u32>,
    /// Where each item is, by item (meaningless while it is absent).
    positions: Vec<Vec2>,
}

impl Grid {
    /// An empty grid covering `width` x `height` with square cells of `cell_size`.
    pub fn new(width: f64, height: f64, cell_size: f64) -> Self {
        let columns = ((width / cell_size).ceil() as usize).max(1);
        let rows = ((height / cell_size).ceil() as usize).max(1);
        let words_per_row = columns.div_ceil(64);
        Grid {
            cell_size,
            columns,
            last_column: (columns - 1) as f64,
            last_row: (rows - 1) as f64,
            cells: vec![SmallVec::new(); columns * rows],
            occupied: vec![0; words_per_row * rows],
            words_per_row,
            home: Vec::new(),
            positions: Vec::new(),
        }
    }

    /// The column (or row) of `value`: `value / cell_size` floored, within 0..=`last`.
    fn coordinate(&self, value: f64, last: f64) -> usize {
        // Truncation is floor for the clamped, non-negative quotient and needs no libm
        // call; clamped as a float, the conversion is a signed one, a single instruction (an
        // unsigned float conversion is a dozen).
        (value / self.cell_size).max(0.0).min(last) as i64 as usize
    }

    /// The cell holding `position` (positions outside the field clamp to the border).
    pub fn cell_of(&self, position: Vec2) -> usize {
        self.coordinate(position.y, self.last_row) * self.columns + self.coordinate(position.x, self.last_column)
    }

    fn occupancy_bit(&self, cell: usize) -> (usize, u64) {
        let (row, column) = (cell / self.columns, cell % self.columns);
        (row * self.words_per_row + column / 64, 1 << (column % 64))
    }

    fn push(&mut self, item: u32, cell: usize) {
        self.cells[cell].push(item);
        self.home[item as usize] = cell as u32;
        let (word, bit) = self.occupancy_bit(cell);
        self.occupied[word] |= bit;
    }

    fn take(&mut self, item: u32) -> usize {
        let index = std::mem::replace(&mut self.home[item as usize], ABSENT);
        assert!(index != ABSENT, "grid item {item} removed while not in the grid");
        let cell = &mut self.cells[index as usize];
        let slot = cell.iter().position(|&i| i == item).expect("grid item missing from its cell");
        cell.swap_remove(slot);
        if cell.is_empty() {
            let (word, bit) = self.occupancy_bit(index as usize);
            self.occupied[word] &= !bit;
        }
        index as usize
    }

    /// Add `item` at `position`.
    pub fn insert(&mut self, item: u32, position: Vec2) {
        if self.home.len() <= item as usize {
            self.home.resize(item as usize + 1, ABSENT);
            self.positions.resize(item as usize + 1, Vec2::ZERO);
        }
        assert!(self.home[item as usize] == ABSENT, "grid item {item} inserted twice");
        self.positions[item as usize] = position;
        self.push(item, self.cell_of(position));
    }

    /// Remove `item`.
    pub fn remove(&mut self, item: u32) {
        self.take(item);
    }

    /// Move `item` to `to`.
    pub fn relocate(&mut self, item: u32, to: Vec2) {
        self.positions[item as usize] = to;
        let cell = self.cell_of(to);
        if self.home[item as usize] != cell as u32 {
            self.take(item);
            self.push(item, cell);
        }
    }

    /// The items of the cells that `bits` marks, cells `first_cell` on (one word of a row),
    /// lowest column first, until `visit` breaks. Inlined: as a call of its own it cost a
    /// tenth of a run.
    #[inline(always)]
    fn visit_cells<B>(&self, mut bits: u64, first_cell: usize, visit: &mut impl FnMut(u32, Vec2) -> ControlFlow<B>) -> ControlFlow<B> {
        while bits != 0 {
            let cell = first_cell + bits.trailing_zeros() as usize;
            bits &= bits - 1;
            for &item in &self.cells[cell] {
                visit(item, self.positions[item as usize])?;
            }
        }
        ControlFlow::Continue(())
    }

    /// Do the cells outgrow a core's cache (`PREFETCH_FROM_BYTES`)? Worked out when asked,
    /// not kept: a field would enter the state digest (D52), and checkpoints of earlier
    /// builds would be refused though their runs are the same.
    fn outgrows_cache(&self) -> bool {
        self.cells.len() * CELL_BYTES > PREFETCH_FROM_BYTES
    }

    /// Ask the cache for the 3 x 3 cells around `item` (if it is in the grid), ahead of a
    /// query there: a hint, which changes no result. On a field whose cells outgrow the
    /// cache, queries waited on their cells (benches/RESULTS.md); on a smaller one this does
    /// nothing. Other targets than x86_64 take no hint: Rust has no stable prefetch for them.
    #[inline(always)]
    pub fn prefetch_around(&self, item: u32) {
        if !self.outgrows_cache() {
            return;
        }
        let Some(&home) = self.home.get(item as usize).filter(|&&home| home != ABSENT) else {
            return;
        };
        #[cfg(target_arch = "x86_64")]
        {
            use core::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
            let cells = self.cells.as_ptr();
            let home = home as usize;
            for row in [home.wrapping_sub(self.columns), home, home + self.columns] {
                // A row's three cells span two cache lines at most (`CELL_BYTES`): ask for its
                // first and its last byte. Rows past the border are addresses outside the
                // cells, which a prefetch never loads.
                let first = cells.wrapping_add(row.wrapping_sub(1)).cast::<i8>();
                let last = cells.wrapping_add(row.wrapping_add(2)).cast::<i8>().wrapping_sub(1);
                // SAFETY: SSE, which `_mm_prefetch` needs, is part of every x86_64; a prefetch
                // only hints: it loads no value and faults on no address.
                unsafe {
                    _mm_prefetch::<_MM_HINT_T0>(first);
                    _mm_prefetch::<_MM_HINT_T0>(last);
                }
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = home;
    }

    /// Call `visit` with every item in a cell overlapping the disk (`center`, `radius`),
    /// and its position: a superset of the items within `radius`, in a fixed order.
    #[inline(always)]
    pub fn for_each_near(&self, center: Vec2, radius: f64, mut visit: impl FnMut(u32, Vec2)) {
        // Never breaks (`Infallible`), so the breaks' tests compile away.
        let _ = self.try_for_each_near::<Infallible>(center, radius, |item, at| {
            visit(item, at);
            ControlFlow::Continue(())
        });
    }

    /// Whether `found` holds for an item in a cell overlapping the disk (`center`,
    /// `radius`), asked in `for_each_near`'s order up to the first that it holds for.
    #[inline(always)]
    pub fn any_near(&self, center: Vec2, radius: f64, mut found: impl FnMut(u32, Vec2) -> bool) -> bool {
        self.try_for_each_near(center, radius, |item, at| if found(item, at) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) })
            .is_break()
    }

    /// `for_each_near`, up to the first item `visit` breaks at. Inlined with its two
    /// wrappers, so that a query compiles into its caller as it did before they were split.
    #[inline(always)]
    fn try_for_each_near<B>(&self, center: Vec2, radius: f64, mut visit: impl FnMut(u32, Vec2) -> ControlFlow<B>) -> ControlFlow<B> {
        let (x0, x1) = (self.coordinate(center.x - radius, self.last_column), self.coordinate(center.x + radius, self.last_column));
        let (y0, y1) = (self.coordinate(center.y - radius, self.last_row), self.coordinate(center.y + radius, self.last_row));
        // (A negative radius, which no caller asks, can wrap these spans: `span_x < 8` comes
        // before `shift + span_x`, which would overflow, and the loops below visit nothing.)
        let (span_x, span_y, shift) = (x1.wrapping_sub(x0), y1.wrapping_sub(y0), x0 % 64);
        if span_x < 8 && span_y < 8 && shift + span_x < 64 {
            // The usual query, a few cells within one word of a row: their occupancy bits
            // packed eight to a row, so that one loop visits the occupied cells, in the same
            // order, and a row with none costs no branch (the row loops below mispredicted
            // often).
            let (mask, mut word) = ((2u64 << span_x) - 1, y0 * self.words_per_row + x0 / 64);
            let mut packed = 0u64;
            for row in 0..span_y + 1 {
                packed |= ((self.occupied[word] >> shift) & mask) << (8 * row);
                word += self.words_per_row;
            }
            let first_cell = y0 * self.columns + x0;
            while packed != 0 {
                let at = packed.trailing_zeros() as usize;
                packed &= packed - 1;
                for &item in &self.cells[first_cell + (at >> 3) * self.columns + (at & 7)] {
                    visit(item, self.positions[item as usize])?;
                }
            }
            return ControlFlow::Continue(());
        }
        // The columns x0..=x1 as bit masks of their words: all of the first word from x0,
        // all of the last up to x1.
        let (first_word, last_word) = (x0 / 64, x1 / 64);
        let (from_x0, to_x1) = (u64::MAX << shift, u64::MAX >> (63 - x1 % 64));
        // Row by row, with the indices stepped rather than multiplied.
        let (mut row_words, mut row_cells) = (y0 * self.words_per_row, y0 * self.columns);
        if first_word == last_word {
            // A query within one word, wider or taller than 8 cells: one mask for every row.
            let (mask, word_cells) = (from_x0 & to_x1, first_word * 64);
            for _ in y0..y1 + 1 {
                self.visit_cells(self.occupied[row_words + first_word] & mask, row_cells + word_cells, &mut visit)?;
                row_words += self.words_per_row;
                row_cells += self.columns;
            }
            return ControlFlow::Continue(());
        }
        for _ in y0..y1 + 1 {
            for w in first_word..last_word + 1 {
                let mut bits = self.occupied[row_words + w];
                if w == first_word {
                    bits &= from_x0;
                }
                if w == last_word {
                    bits &= to_x1;
                }
                self.visit_cells(bits, row_cells + w * 64, &mut visit)?;
            }
            row_words += self.words_per_row;
            row_cells += self.columns;
        }
        ControlFlow::Continue(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The column of a value is its quotient by the cell size, floored, as a division
    /// gives it, right at cell borders too.
    #[test]
    fn coordinates_floor_the_quotient_exactly() {
        let mut rng = forage_core::rng_stream(11, 0);
        for _ in 0..200_000 {
            use rand::Rng;
            let cell_size: f64 = rng.random_range(0.01..30.0);
            let grid = Grid::new(1001.0 * cell_size, cell_size, cell_size);
            // Values near multiples of the cell size, where rounding decides the column.
            let k: f64 = rng.random_range(0.0..1000.0f64).floor();
            let value = k * cell_size + rng.random_range(-1e-12..1e-12) * cell_size;
            let expected = if value / cell_size <= 0.0 { 0 } else { ((value / cell_size) as usize).min(grid.columns - 1) };
            assert_eq!(grid.coordinate(value, grid.last_column), expected, "value {value}, cell size {cell_size}");
        }
    }

    /// A prefetch takes any item: in a corner or border cell, removed, or never inserted.
    #[test]
    fn a_prefetch_takes_any_item() {
        // 200 x 200 cells outgrow the cache, so this grid asks for them.
        let mut grid = Grid::new(200.0, 200.0, 1.0);
        assert!(grid.outgrows_cache());
        let corners = [(0.0, 0.0), (199.99, 0.0), (0.0, 199.99), (199.99, 199.99), (100.0, 100.0)];
        for (item, &(x, y)) in corners.iter().enumerate() {
            grid.insert(item as u32, Vec2::new(x, y));
        }
        grid.remove(4);
        for item in 0..8 {
            grid.prefetch_around(item);
        }
        let mut found = Vec::new();
        grid.for_each_near(Vec2::new(100.0, 100.0), 200.0, |item, _| found.push(item));
        found.sort_unstable();
        assert_eq!(found, [0, 1, 2, 3]);
    }

    /// `any_near` asks items in `for_each_near`'s order and stops at the first it holds for.
    #[test]
    fn any_near_asks_in_order_up_to_the_first_found() {
        // 100 columns, two words a row: the packed, the one-word and the general paths.
        let mut grid = Grid::new(100.0, 100.0, 1.0);
        let mut rng = forage_core::rng_stream(5, 0);
        for item in 0..2000 {
            use rand::Rng;
            grid.insert(item, Vec2::new(rng.random_range(0.0..100.0), rng.random_range(0.0..100.0)));
        }
        for (center, radius) in [(Vec2::new(50.0, 50.0), 3.0), (Vec2::new(1.0, 99.0), 30.0), (Vec2::new(20.0, 60.0), 140.0)] {
            let mut all = Vec::new();
            grid.for_each_near(center, radius, |item, at| all.push((item, at)));
            assert!(all.len() > 3, "a query of {all:?}");
            for stop in [0, all.len() / 2, all.len() - 1] {
                let mut asked = Vec::new();
                let found = grid.any_near(center, radius, |item, at| {
                    asked.push((item, at));
                    asked.len() == stop + 1
                });
                assert!(found);
                assert_eq!(asked, all[..=stop]);
            }
            let mut asked = 0;
            assert!(!grid.any_near(center, radius, |_, _| {
                asked += 1;
                false
            }));
            assert_eq!(asked, all.len());
        }
    }

    /// Cells that fit in the cache are not asked for; a field of 25,600 robots' are.
    #[test]
    fn only_cells_that_outgrow_the_cache_are_prefetched() {
        assert!(!Grid::new(100.0, 100.0, 1.2).outgrows_cache());
        assert!(Grid::new(1600.0, 1600.0, 1.2).outgrows_cache());
    }

    /// Usual queries either side of a word's edge (column 64) visit their cells in row order,
    /// as the general loops do.
    #[test]
    fn a_usual_query_across_a_words_edge_keeps_the_row_order() {
        let mut grid = Grid::new(130.0, 6.0, 1.0);
        let item = |column: usize, row: usize| (row * 130 + column) as u32;
        for row in 0..6 {
            for column in 50..80 {
                grid.insert(item(column, row), Vec2::new(column as f64 + 0.5, row as f64 + 0.5));
            }
        }
        for tenth in 560..730 {
            let center = Vec2::new(f64::from(tenth) / 10.0, 2.7);
            let mut visited = Vec::new();
            grid.for_each_near(center, 1.2, |i, _| visited.push(i));
            let columns = (center.x - 1.2) as usize..=(center.x + 1.2) as usize;
            let expected: Vec<u32> = (1..=3).flat_map(|row| columns.clone().map(move |column| item(column, row))).collect();
            assert_eq!(visited, expected, "centre {center:?}");
        }
    }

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
                grid.relocate(i as u32, to);
                positions[i] = to;
            }
            let center = Vec2::new(center.0, center.1);
            let mut found = Vec::new();
            grid.for_each_near(center, radius, |i, _| found.push(i));
            let mut within: Vec<u32> = (0..positions.len() as u32)
                .filter(|&i| positions[i as usize].distance(center) <= radius)
                .collect();
            within.retain(|i| !found.contains(i));
            prop_assert!(within.is_empty(), "grid missed items {:?}", within);
            found.sort();
            found.dedup();
            prop_assert_eq!(found.len(), {
                let mut all = Vec::new();
                grid.for_each_near(center, radius, |i, _| all.push(i));
                all.len()
            }, "an item is listed twice");
        }

        /// Queries visit items, at their latest positions, in the order a plain list per
        /// cell holds them (collision sweeps break ties by it): cell by cell, row by row,
        /// and within a cell as pushes and swap-removals left it.
        #[test]
        fn grid_query_keeps_the_order_of_a_list_per_cell(
            points in prop::collection::vec((0.0f64..100.0, 0.0f64..60.0), 1..80),
            moves in prop::collection::vec((0usize..80, 0.0f64..100.0, 0.0f64..60.0, prop::bool::ANY), 0..80),
            center in (-5.0f64..105.0, -5.0f64..65.0),
            radius in -5.0f64..30.0,
            cell_size in 0.3f64..25.0,
        ) {
            let mut grid = Grid::new(100.0, 60.0, cell_size);
            let mut lists: Vec<Vec<u32>> = vec![Vec::new(); grid.cells.len()];
            let mut inside = vec![true; points.len()];
            let remove_from = |lists: &mut Vec<Vec<u32>>, cell: usize, item: u32| {
                let slot = lists[cell].iter().position(|&i| i == item).unwrap();
                lists[cell].swap_remove(slot);
            };
            let mut cells: Vec<usize> = Vec::new();
            let mut positions: Vec<Vec2> = points.iter().map(|&(x, y)| Vec2::new(x, y)).collect();
            for (i, &(x, y)) in points.iter().enumerate() {
                let p = Vec2::new(x, y);
                grid.insert(i as u32, p);
                cells.push(grid.cell_of(p));
                lists[grid.cell_of(p)].push(i as u32);
            }
            for &(i, x, y, toggle) in &moves {
                let i = i % points.len();
                let to = Vec2::new(x, y);
                match (inside[i], toggle) {
                    (true, true) => {
                        grid.remove(i as u32);
                        remove_from(&mut lists, cells[i], i as u32);
                        inside[i] = false;
                    }
                    (false, _) => {
                        grid.insert(i as u32, to);
                        positions[i] = to;
                        lists[grid.cell_of(to)].push(i as u32);
                        cells[i] = grid.cell_of(to);
                        inside[i] = true;
                    }
                    (true, false) => {
                        grid.relocate(i as u32, to);
                        positions[i] = to;
                        if grid.cell_of(to) != cells[i] {
                            remove_from(&mut lists, cells[i], i as u32);
                            lists[grid.cell_of(to)].push(i as u32);
                            cells[i] = grid.cell_of(to);
                        }
                    }
                }
            }
            let center = Vec2::new(center.0, center.1);
            let mut visited = Vec::new();
            grid.for_each_near(center, radius, |i, at| visited.push((i, at)));
            let (x0, x1) = (grid.coordinate(center.x - radius, grid.last_column), grid.coordinate(center.x + radius, grid.last_column));
            let (y0, y1) = (grid.coordinate(center.y - radius, grid.last_row), grid.coordinate(center.y + radius, grid.last_row));
            let expected: Vec<(u32, Vec2)> = (y0..=y1)
                .flat_map(|row| (x0..=x1).map(move |column| row * grid.columns + column))
                .flat_map(|cell| lists[cell].iter().map(|&i| (i, positions[i as usize])))
                .collect();
            prop_assert_eq!(visited, expected);
        }
    }
}
