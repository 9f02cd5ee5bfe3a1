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
        Vec2::new(libm::cos(angle), libm::sin(angle))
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

    /// This vector turned by `angle` radians counter-clockwise.
    pub fn rotated(self, angle: f64) -> Vec2 {
        let (s, c) = (libm::sin(angle), libm::cos(angle));
        Vec2::new(c * self.x - s * self.y, s * self.x + c * self.y)
    }

    /// The vector turned a quarter counter-clockwise.
    pub fn perpendicular(self) -> Vec2 {
        Vec2::new(-self.y, self.x)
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
        a => a.rem_euclid(TAU),
    }
}

/// Signed smallest turn from `from` to `to`, in (-pi, pi].
pub fn angle_between(from: f64, to: f64) -> f64 {
    let d = wrap_angle(to - from);
    if d > core::f64::consts::PI {
        d - core::f64::consts::TAU
    } else {
        d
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
    fn angle_between_takes_the_short_way_round() {
        let turn = angle_between(0.1, core::f64::consts::TAU - 0.1);
        assert!((turn + 0.2).abs() < 1e-12, "expected -0.2, got {turn}");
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
