//! Where a moving disk first touches something: the exact test after every broad phase of
//! a collision sweep (robots, landmarks, the ends of walls), shared by motion and walls.

use forage_core::Vec2;

/// Gap kept between touching bodies, so rounding never turns contact into overlap.
pub(crate) const SKIN: f64 = 1e-9;

/// First contact of a disk centre moving from `from` by `d` (of length `length`) with the
/// circle (`center`, `reach`): the fraction of `d` and the contact normal. Moving away
/// never touches.
pub(crate) fn circle_contact(from: Vec2, d: Vec2, length: f64, center: Vec2, reach: f64) -> Option<(f64, Vec2)> {
    debug_assert!(length.is_finite(), "a move of length {length}");
    let m = from - center;
    let b = m.dot(d);
    // A cheap reject first, a case the exact test below also rejects: a circle out of
    // reach of this move (by a relative margin no rounding can cross). Most robots a sweep
    // visits are out of reach; a reject of receding ones before it, a branch that went
    // either way, cost more than it saved (benches/RESULTS.md).
    let distance_squared = m.dot(m);
    let far = (reach + SKIN + length) * (1.0 + 1e-6);
    if distance_squared > far * far {
        return None;
    }
    // Tangential or outward moves never enter the circle (with slack for rounding).
    if b >= -1e-12 * length * distance_squared.sqrt() {
        return None;
    }
    let c = distance_squared - (reach + SKIN) * (reach + SKIN);
    let normal_at = |point: Vec2| {
        let n = point - center;
        let size = n.length();
        if size > 0.0 { n / size } else { -d / length }
    };
    if c <= 0.0 {
        return Some((0.0, normal_at(from)));
    }
    let a = d.dot(d);
    let discriminant = b * b - a * c;
    if discriminant < 0.0 {
        return None;
    }
    let t = (-b - discriminant.sqrt()) / a;
    (t <= 1.0).then(|| (t.max(0.0), normal_at(from + d * t)))
}
