//! Complex numbers and Möbius transforms of the extended plane (NOTES-algorithms §1.3).
//!
//! A Möbius transform is `m(z) = (a z + b) / (c z + d)` with `ad - bc = 1` (normalised for
//! numerical hygiene). The exact fit from three correspondences uses the cross-ratio matrix
//! `S(z1, z2, z3) = [[z2 - z3, -z1 (z2 - z3)], [z2 - z1, -z3 (z2 - z1)]]` (sends z1 -> 0,
//! z2 -> 1, z3 -> inf) and `M = S(w)^{-1} S(z)`.

use std::ops::{Add, Div, Mul, Neg, Sub};

/// A complex number in f64.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct C64 {
    pub re: f64,
    pub im: f64,
}

impl C64 {
    pub const ZERO: C64 = C64 { re: 0.0, im: 0.0 };
    pub const ONE: C64 = C64 { re: 1.0, im: 0.0 };
    #[inline]
    pub const fn new(re: f64, im: f64) -> C64 {
        C64 { re, im }
    }
    #[inline]
    pub fn norm_sqr(self) -> f64 {
        self.re * self.re + self.im * self.im
    }
    #[inline]
    pub fn abs(self) -> f64 {
        self.re.hypot(self.im)
    }
    #[inline]
    pub fn conj(self) -> C64 {
        C64::new(self.re, -self.im)
    }
    #[inline]
    pub fn is_finite(self) -> bool {
        self.re.is_finite() && self.im.is_finite()
    }
    /// Principal square root.
    pub fn sqrt(self) -> C64 {
        let r = self.abs();
        let re = ((r + self.re) * 0.5).max(0.0).sqrt();
        let im = ((r - self.re) * 0.5).max(0.0).sqrt();
        C64::new(re, if self.im < 0.0 { -im } else { im })
    }
    /// `e^{i t}`.
    pub fn cis(t: f64) -> C64 {
        C64::new(t.cos(), t.sin())
    }
}

impl Add for C64 {
    type Output = C64;
    #[inline]
    fn add(self, o: C64) -> C64 {
        C64::new(self.re + o.re, self.im + o.im)
    }
}
impl Sub for C64 {
    type Output = C64;
    #[inline]
    fn sub(self, o: C64) -> C64 {
        C64::new(self.re - o.re, self.im - o.im)
    }
}
impl Mul for C64 {
    type Output = C64;
    #[inline]
    fn mul(self, o: C64) -> C64 {
        C64::new(
            self.re * o.re - self.im * o.im,
            self.re * o.im + self.im * o.re,
        )
    }
}
impl Mul<f64> for C64 {
    type Output = C64;
    #[inline]
    fn mul(self, s: f64) -> C64 {
        C64::new(self.re * s, self.im * s)
    }
}
impl Div for C64 {
    type Output = C64;
    #[inline]
    fn div(self, o: C64) -> C64 {
        let d = o.norm_sqr();
        C64::new(
            (self.re * o.re + self.im * o.im) / d,
            (self.im * o.re - self.re * o.im) / d,
        )
    }
}
impl Neg for C64 {
    type Output = C64;
    #[inline]
    fn neg(self) -> C64 {
        C64::new(-self.re, -self.im)
    }
}

/// A point of the extended complex plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ExtPoint {
    Finite(C64),
    Infinity,
}

/// `m(z) = (a z + b) / (c z + d)`, `ad - bc = 1`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mobius {
    pub a: C64,
    pub b: C64,
    pub c: C64,
    pub d: C64,
}

/// Why a Möbius fit failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MobiusError {
    #[error("degenerate triplet: points {0} and {1} coincide (or are not finite)")]
    Degenerate(usize, usize),
}

impl Mobius {
    pub const IDENTITY: Mobius = Mobius {
        a: C64::ONE,
        b: C64::ZERO,
        c: C64::ZERO,
        d: C64::ONE,
    };

    /// Scale to determinant 1; `None` if the matrix is singular or not finite.
    fn normalised(a: C64, b: C64, c: C64, d: C64) -> Option<Mobius> {
        let det = a * d - b * c;
        if !det.is_finite() || det.abs() <= 0.0 {
            return None;
        }
        let s = C64::ONE / det.sqrt();
        let m = Mobius {
            a: a * s,
            b: b * s,
            c: c * s,
            d: d * s,
        };
        (m.a.is_finite() && m.b.is_finite() && m.c.is_finite() && m.d.is_finite()).then_some(m)
    }

    /// The transform sending `z1 -> 0, z2 -> 1, z3 -> inf` (the cross-ratio matrix).
    pub fn cross_ratio(z: [C64; 3]) -> Result<Mobius, MobiusError> {
        let scale = z.iter().map(|p| p.abs()).fold(0.0, f64::max).max(1e-300);
        for (i, j) in [(0, 1), (0, 2), (1, 2)] {
            if !z[i].is_finite()
                || (z[i] - z[j]).abs().is_nan()
                || (z[i] - z[j]).abs() <= 1e-14 * scale
            {
                return Err(MobiusError::Degenerate(i, j));
            }
        }
        let [z1, z2, z3] = z;
        Mobius::normalised(z2 - z3, -(z1 * (z2 - z3)), z2 - z1, -(z3 * (z2 - z1)))
            .ok_or(MobiusError::Degenerate(0, 1))
    }

    /// The unique Möbius map with `m(z_k) = w_k`, k = 1..3 (exact fit by cross-ratios).
    pub fn exact_fit(z: [C64; 3], w: [C64; 3]) -> Result<Mobius, MobiusError> {
        let sz = Mobius::cross_ratio(z)?;
        let sw = Mobius::cross_ratio(w)?;
        Ok(sw.inverse().compose(&sz))
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Mobius {
        Mobius {
            a: self.d,
            b: -self.b,
            c: -self.c,
            d: self.a,
        }
    }

    /// `self ∘ other` (apply `other` first).
    pub fn compose(&self, o: &Mobius) -> Mobius {
        let (a, b, c, d) = (
            self.a * o.a + self.b * o.c,
            self.a * o.b + self.b * o.d,
            self.c * o.a + self.d * o.c,
            self.c * o.b + self.d * o.d,
        );
        Mobius::normalised(a, b, c, d).unwrap_or(Mobius { a, b, c, d })
    }

    /// `m(z)` for finite z; `None` at the pole (`cz + d = 0`).
    #[inline]
    pub fn apply(&self, z: C64) -> Option<C64> {
        let den = self.c * z + self.d;
        if den.norm_sqr() == 0.0 {
            return None;
        }
        let w = (self.a * z + self.b) / den;
        w.is_finite().then_some(w)
    }

    /// `m` on the extended plane.
    pub fn apply_ext(&self, z: ExtPoint) -> ExtPoint {
        match z {
            ExtPoint::Finite(z) => self.apply(z).map_or(ExtPoint::Infinity, ExtPoint::Finite),
            ExtPoint::Infinity => {
                if self.c.norm_sqr() == 0.0 {
                    ExtPoint::Infinity
                } else {
                    ExtPoint::Finite(self.a / self.c)
                }
            }
        }
    }

    /// `|m'(z)|^2 = 1 / |cz + d|^4` (area scale factor of the map at z).
    #[inline]
    pub fn area_scale(&self, z: C64) -> f64 {
        let den = (self.c * z + self.d).norm_sqr();
        1.0 / (den * den)
    }
}

/// The cube roots of unity, BIM's canonical frame for a triplet.
pub fn canonical_triplet() -> [C64; 3] {
    let t = 2.0 * std::f64::consts::PI / 3.0;
    [C64::ONE, C64::cis(t), C64::cis(2.0 * t)]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: C64, b: C64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + b.abs())
    }

    #[test]
    fn exact_fit_reproduces_three_correspondences_and_a_known_map() {
        // A known Möbius map; fit it from three points, then check it on other points.
        let truth = Mobius::normalised(
            C64::new(1.3, -0.2),
            C64::new(0.4, 2.0),
            C64::new(-0.7, 0.5),
            C64::new(2.2, 0.1),
        )
        .unwrap();
        let z = [C64::new(0.1, 0.2), C64::new(-1.5, 0.7), C64::new(3.0, -2.0)];
        let w = z.map(|p| truth.apply(p).unwrap());
        let m = Mobius::exact_fit(z, w).unwrap();
        for k in 0..3 {
            assert!(close(m.apply(z[k]).unwrap(), w[k], 1e-13));
        }
        for p in [C64::new(0.0, 0.0), C64::new(5.0, 5.0), C64::new(-0.3, -4.0)] {
            assert!(close(m.apply(p).unwrap(), truth.apply(p).unwrap(), 1e-12));
        }
        // det 1, inverse and composition
        let det = m.a * m.d - m.b * m.c;
        assert!(close(det, C64::ONE, 1e-13));
        let id = m.inverse().compose(&m);
        let p = C64::new(0.7, -0.9);
        assert!(close(id.apply(p).unwrap(), p, 1e-13));
        // canonical frame: T2^{-1} ∘ T1 sends z to w
        let y = canonical_triplet();
        let t1 = Mobius::exact_fit(z, y).unwrap();
        let t2 = Mobius::exact_fit(w, y).unwrap();
        let cand = t2.inverse().compose(&t1);
        assert!(close(
            cand.apply(p).unwrap(),
            truth.apply(p).unwrap(),
            1e-12
        ));
    }

    #[test]
    fn degenerate_triplets_are_refused() {
        let z = [C64::new(1.0, 0.0), C64::new(1.0, 0.0), C64::new(0.0, 1.0)];
        assert_eq!(Mobius::cross_ratio(z), Err(MobiusError::Degenerate(0, 1)));
    }

    #[test]
    fn area_scale_matches_finite_differences() {
        let m = Mobius::exact_fit(
            [C64::new(0.0, 0.0), C64::new(1.0, 0.0), C64::new(0.0, 1.0)],
            [C64::new(0.3, 0.1), C64::new(2.0, -1.0), C64::new(-1.0, 0.5)],
        )
        .unwrap();
        let z = C64::new(0.4, 0.3);
        let h = 1e-6;
        let dz = (m.apply(z + C64::new(h, 0.0)).unwrap() - m.apply(z).unwrap()) * (1.0 / h);
        assert!((dz.norm_sqr() - m.area_scale(z)).abs() < 1e-5 * m.area_scale(z));
    }
}
