//! Plane vectors, with the trigonometry taken from `libm` so that every machine computes
//! the same bits (the platform's libm may differ in the last place; DESIGN 1.4).

use core::ops::{Add, Div, Mul, Neg, Sub};

/// A point or displacement in the plane.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Vec2 {
    pub x: f64,
    pub y: f64,
}

impl Vec2 {
    /// The zero vector.
    pub const ZERO: Vec2 = Vec2 { x: 0.0, y: 0.0 };

    /// A vector from its coordinates.
    pub const fn new(x: f64, y: f64) -> Self {
        Vec2 { x, y }
    }

    /// The unit vector at `angle` radians from the x axis.
    pub fn from_angle(angle: f64) -> Self {
        // One argument reduction for both: the same bits as `cos` and `sin` apart (a test
        // holds them to it), at about half the cost.
        let (sin, cos) = libm::sincos(angle);
        Vec2::new(cos, sin)
    }

    /// Dot product.
    pub fn dot(self, other: Vec2) -> f64 {
        self.x * other.x + self.y * other.y
    }

    /// Squared length.
    pub fn length_squared(self) -> f64 {
        self.dot(self)
    }

    /// Length (`sqrt` is exactly rounded by IEEE 754, so portable).
    pub fn length(self) -> f64 {
        self.length_squared().sqrt()
    }

    /// Distance to another point.
    pub fn distance(self, other: Vec2) -> f64 {
        (self - other).length()
    }

    /// Angle from the x axis, in (-pi, pi].
    pub fn angle(self) -> f64 {
        libm::atan2(self.y, self.x)
    }

    /// The vector turned a quarter counter-clockwise.
    pub fn perpendicular(self) -> Vec2 {
        Vec2::new(-self.y, self.x)
    }

    /// z component of the cross product: positive when `other` lies to the left.
    pub fn cross(self, other: Vec2) -> f64 {
        self.x * other.y - self.y * other.x
    }

    /// This vector turned by the rotation `turn` (a unit vector: cos and sin of the angle).
    pub fn turned(self, turn: Vec2) -> Vec2 {
        Vec2::new(turn.x * self.x - turn.y * self.y, turn.y * self.x + turn.x * self.y)
    }

    /// This vector in the frame whose x axis is the unit vector `axis`.
    pub fn in_frame(self, axis: Vec2) -> Vec2 {
        Vec2::new(self.dot(axis), axis.cross(self))
    }

    /// The unit vector along this one; `fallback` for the zero vector.
    pub fn normalized_or(self, fallback: Vec2) -> Vec2 {
        let length = self.length();
        if length > 0.0 { self / length } else { fallback }
    }
}

impl Add for Vec2 {
    type Output = Vec2;
    fn add(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x + o.x, self.y + o.y)
    }
}

impl Sub for Vec2 {
    type Output = Vec2;
    fn sub(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x - o.x, self.y - o.y)
    }
}

impl Mul<f64> for Vec2 {
    type Output = Vec2;
    fn mul(self, k: f64) -> Vec2 {
        Vec2::new(self.x * k, self.y * k)
    }
}

impl Div<f64> for Vec2 {
    type Output = Vec2;
    fn div(self, k: f64) -> Vec2 {
        Vec2::new(self.x / k, self.y / k)
    }
}

impl Neg for Vec2 {
    type Output = Vec2;
    fn neg(self) -> Vec2 {
        Vec2::new(-self.x, -self.y)
    }
}

/// `angle` wrapped into [0, 2 pi).
pub fn wrap_angle(angle: f64) -> f64 {
    use core::f64::consts::TAU;
    // Headings drift by less than a turn per step: two comparisons beat a division.
    match angle {
        a if (0.0..TAU).contains(&a) => a,
        a if (-TAU..0.0).contains(&a) && a + TAU < TAU => a + TAU,
        a => match a.rem_euclid(TAU) {
            wrapped if wrapped < TAU => wrapped,
            _ => 0.0, // rem_euclid rounds a tiny negative angle up to TAU itself
        },
    }
}

/// `base` raised to a whole power by repeated squaring: plain multiplications, so the
/// same bits everywhere, unlike `powi`, whose accuracy the platform decides.
pub fn pow_u64(base: f64, mut exponent: u64) -> f64 {
    let (mut result, mut square) = (1.0, base);
    while exponent > 0 {
        if exponent & 1 == 1 {
            result *= square;
        }
        square *= square;
        exponent >>= 1;
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turning_and_frames_agree_with_angles() {
        let v = Vec2::new(3.0, 1.0);
        let turn = Vec2::from_angle(0.7);
        let expected = Vec2::from_angle(v.angle() + 0.7) * v.length();
        assert!((v.turned(turn) - expected).length() < 1e-12);
        let axis = Vec2::from_angle(0.7);
        assert!((expected.in_frame(axis) - v).length() < 1e-12, "in_frame undoes the turn");
        assert!(Vec2::new(1.0, 0.0).cross(Vec2::new(0.0, 1.0)) > 0.0, "left is positive");
    }

    /// `from_angle` takes `sincos`: the bits of `cos` and `sin` taken apart, at every size
    /// of angle (each range reduces the argument its own way), as runs had them before.
    #[test]
    fn from_angle_has_the_bits_of_cos_and_sin() {
        use rand::Rng;
        let mut rng = crate::rng_stream(17, 0);
        let special = [0.0, -0.0, 1e-300, 1e-9, core::f64::consts::FRAC_PI_4, core::f64::consts::PI, 1e6, 1e300, f64::MAX];
        let drawn = (0..400_000).map(|k| {
            let magnitude = 10f64.powi(k % 24 - 12);
            rng.random_range(-1.0..1.0) * magnitude
        });
        for angle in special.into_iter().chain(special.map(|a| -a)).chain(drawn) {
            let v = Vec2::from_angle(angle);
            assert_eq!((v.x.to_bits(), v.y.to_bits()), (libm::cos(angle).to_bits(), libm::sin(angle).to_bits()), "angle {angle:e}");
        }
    }

    #[test]
    fn pow_u64_matches_repeated_multiplication() {
        let mut expected = 1.0;
        for k in 0..300u64 {
            let got = pow_u64(0.99, k);
            assert!((got - expected).abs() <= 1e-14 * expected, "0.99^{k}: {got} vs {expected}");
            expected *= 0.99;
        }
    }
}
