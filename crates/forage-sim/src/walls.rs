//! Walls inside the field (`field.walls`, beyond the paper's empty rectangle): polylines
//! of line segments that robots collide with, a closed one a solid polygon, and, with
//! `field.walls_block_sight`, that hide whatever lies behind them (D53).
//!
//! A world without walls asks nothing of this module that costs a step: every query is a
//! loop over no segments, so the paper's scenarios keep their results exactly.

use forage_core::Vec2;

use crate::contact::{circle_contact, SKIN};
use crate::scenario::FieldSpec;


/// One straight piece of wall.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment {
    pub a: Vec2,
    pub b: Vec2,
}

impl Segment {
    /// The point of the segment nearest `point`.
    fn nearest(&self, point: Vec2) -> Vec2 {
        let ab = self.b - self.a;
        let t = ((point - self.a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0);
        self.a + ab * t
    }

    /// Do the segments `from`-`to` and this one cross (touching counts)?
    fn crosses(&self, from: Vec2, to: Vec2) -> bool {
        let side = |p: Vec2, q: Vec2, r: Vec2| (q - p).cross(r - p);
        let (d1, d2) = (side(self.a, self.b, from), side(self.a, self.b, to));
        let (d3, d4) = (side(from, to, self.a), side(from, to, self.b));
        d1 * d2 <= 0.0 && d3 * d4 <= 0.0 && !(d1 == 0.0 && d2 == 0.0 && !self.overlaps_collinear(from, to))
    }

    /// For collinear segments: do they share a point?
    fn overlaps_collinear(&self, from: Vec2, to: Vec2) -> bool {
        let axis = self.b - self.a;
        let along = |p: Vec2| (p - self.a).dot(axis);
        let (lo, hi) = (along(from).min(along(to)), along(from).max(along(to)));
        hi >= 0.0 && lo <= axis.length_squared()
    }
}

/// The walls of a world.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Walls {
    pub segments: Vec<Segment>,
    /// The closed walls, as polygons (their insides are solid).
    pub solids: Vec<Vec<Vec2>>,
    /// Walls hide what lies behind them.
    pub block_sight: bool,
}

impl Walls {
    /// The walls of a scenario's field.
    pub fn of(field: &FieldSpec) -> Walls {
        let mut walls = Walls { block_sight: field.walls_block_sight, ..Walls::default() };
        for wall in &field.walls {
            let points: Vec<Vec2> = wall.points.iter().map(|&(x, y)| Vec2::new(x, y)).collect();
            walls.segments.extend(points.windows(2).map(|pair| Segment { a: pair[0], b: pair[1] }));
            if wall.closed && points.len() > 2 {
                walls.segments.push(Segment { a: points[points.len() - 1], b: points[0] });
                walls.solids.push(points);
            }
        }
        walls
    }

    /// The first contact of a disk of radius `radius` whose centre moves from `from` by
    /// `d` (of length `length`) with any wall: the fraction of `d` and the unit normal of
    /// the wall's surface there, pointing at the disk. Moving away never touches.
    #[inline]
    pub fn contact(&self, from: Vec2, d: Vec2, length: f64, radius: f64) -> Option<(f64, Vec2)> {
        // Every moving step asks: a field without walls answers before any set-up.
        if self.segments.is_empty() {
            return None;
        }
        self.first_contact(from, d, length, radius)
    }

    fn first_contact(&self, from: Vec2, d: Vec2, length: f64, radius: f64) -> Option<(f64, Vec2)> {
        let mut best: Option<(f64, Vec2)> = None;
        let reach = radius + SKIN;
        for segment in &self.segments {
            // Out of this move's reach: skipped (by a margin no rounding can cross).
            if from.distance(segment.nearest(from)) > (reach + length) * (1.0 + 1e-6) {
                continue;
            }
            let mut consider = |t: f64, normal: Vec2| {
                if best.is_none_or(|(kept, _)| t < kept) {
                    best = Some((t, normal));
                }
            };
            // The segment's side faces: the lines `reach` either side of it.
            let ab = segment.b - segment.a;
            let span = ab.length();
            let along = ab / span;
            let normal = along.perpendicular();
            let (offset, closing) = ((from - segment.a).dot(normal), d.dot(normal));
            let side = if offset >= 0.0 { normal } else { -normal };
            if offset.abs() <= reach {
                let at = (from - segment.a).dot(along);
                if (0.0..=span).contains(&at) && offset * closing < 0.0 {
                    consider(0.0, side);
                }
            } else if offset * closing < 0.0 {
                let t = (offset.abs() - reach) / closing.abs();
                let at = (from + d * t - segment.a).dot(along);
                if t <= 1.0 && (0.0..=span).contains(&at) {
                    consider(t, side);
                }
            }
            // Its ends: circles of `radius` round them.
            for end in [segment.a, segment.b] {
                if let Some((t, normal)) = circle_contact(from, d, length, end, radius) {
                    consider(t, normal);
                }
            }
        }
        best
    }

    /// Is a disk of `radius` at `point` clear of every wall and outside every solid?
    pub fn clear(&self, point: Vec2, radius: f64) -> bool {
        self.segments.iter().all(|segment| point.distance(segment.nearest(point)) >= radius + SKIN)
            && !self.solids.iter().any(|polygon| inside(polygon, point))
    }

    /// Can something at `from` see something at `to`: no wall in between, or walls that
    /// do not block sight?
    pub fn sight(&self, from: Vec2, to: Vec2) -> bool {
        !self.block_sight || !self.between(from, to)
    }

    /// Does a wall stand between `from` and `to`?
    pub fn between(&self, from: Vec2, to: Vec2) -> bool {
        self.segments.iter().any(|segment| segment.crosses(from, to))
    }
}

/// Is `point` inside the polygon (even-odd rule)?
fn inside(polygon: &[Vec2], point: Vec2) -> bool {
    let mut inside = false;
    for (i, &a) in polygon.iter().enumerate() {
        let b = polygon[(i + 1) % polygon.len()];
        if (a.y > point.y) != (b.y > point.y) && point.x < a.x + (point.y - a.y) / (b.y - a.y) * (b.x - a.x) {
            inside = !inside;
        }
    }
    inside
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::WallSpec;

    fn field(walls: Vec<WallSpec>) -> FieldSpec {
        FieldSpec { width: 10.0, height: 10.0, walls, walls_block_sight: true }
    }

    fn wall(points: &[(f64, f64)], closed: bool) -> WallSpec {
        WallSpec { points: points.to_vec(), closed }
    }

    #[test]
    fn a_disk_driving_into_a_wall_stops_at_its_face_and_slides_off_its_end() {
        let walls = Walls::of(&field(vec![wall(&[(5.0, 2.0), (5.0, 8.0)], false)]));
        // Head-on: the face is 5 - 0.5 = 4.5 away from x = 3, 1.5 of a move of 2.
        let (t, normal) = walls.contact(Vec2::new(3.0, 5.0), Vec2::new(2.0, 0.0), 2.0, 0.5).unwrap();
        assert!((t - 0.75).abs() < 1e-9 && normal == Vec2::new(-1.0, 0.0), "{t} {normal:?}");
        // Past the end, grazing the end's circle from below.
        let (t, normal) = walls.contact(Vec2::new(5.0, 0.0), Vec2::new(0.0, 2.0), 2.0, 0.5).unwrap();
        assert!((t - 0.75).abs() < 1e-9 && normal == Vec2::new(0.0, -1.0), "{t} {normal:?}");
        // Moving away, or along, touches nothing.
        assert_eq!(walls.contact(Vec2::new(4.0, 5.0), Vec2::new(-1.0, 0.0), 1.0, 0.5), None);
        assert_eq!(walls.contact(Vec2::new(4.0, 5.0), Vec2::new(0.0, 1.0), 1.0, 0.5), None);
    }

    #[test]
    fn a_closed_wall_is_solid_and_walls_hide_what_lies_behind_them() {
        let square = wall(&[(4.0, 4.0), (6.0, 4.0), (6.0, 6.0), (4.0, 6.0)], true);
        let walls = Walls::of(&field(vec![square]));
        assert_eq!(walls.segments.len(), 4);
        assert!(!walls.clear(Vec2::new(5.0, 5.0), 0.1), "inside the solid");
        assert!(!walls.clear(Vec2::new(3.95, 5.0), 0.1), "touching its face");
        assert!(walls.clear(Vec2::new(3.5, 5.0), 0.1));
        assert!(!walls.sight(Vec2::new(2.0, 5.0), Vec2::new(8.0, 5.0)));
        assert!(walls.sight(Vec2::new(2.0, 2.0), Vec2::new(8.0, 2.0)));
        let seen_through = Walls { block_sight: false, ..walls };
        assert!(seen_through.sight(Vec2::new(2.0, 5.0), Vec2::new(8.0, 5.0)));
        assert!(seen_through.between(Vec2::new(2.0, 5.0), Vec2::new(8.0, 5.0)), "a wall stands there all the same");
    }
}
