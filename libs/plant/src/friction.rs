//! Tyre–runway friction curves μ(λ) and their optimum (paper eq. 4–5).

use slipstream_schemas::SurfaceCode;

/// The peak of a friction curve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Optimum {
    /// Slip λ* at which friction peaks.
    pub slip: f64,
    /// Peak friction μ* = μ(λ*).
    pub friction: f64,
}

/// A friction curve whose parameters cannot describe a braking surface.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrictionError {
    #[error("Burckhardt parameters must be finite with c1, c2 > 0, c3 ≥ 0 and a peak inside 0 < λ* < 1 (got c1 = {c1}, c2 = {c2}, c3 = {c3})")]
    Burckhardt { c1: f64, c2: f64, c3: f64 },
    #[error("Pacejka parameters must be finite and positive with e < 1 (got b = {b}, c = {c}, d = {d}, e = {e})")]
    Pacejka { b: f64, c: f64, d: f64, e: f64 },
}

/// A friction curve μ(λ) on slip λ ∈ [0, 1].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Friction {
    /// μ = c1 (1 − e^(−c2 λ)) − c3 λ (paper eq. 4).
    Burckhardt { c1: f64, c2: f64, c3: f64 },
    /// μ = d sin(c atan(b λ − e (b λ − atan(b λ)))) (paper eq. 5, the Magic Formula).
    Pacejka { b: f64, c: f64, d: f64, e: f64 },
}

impl Friction {
    /// Burckhardt parameters of a named surface (Kiencke & Nielsen), or `None` for `Custom`.
    pub const fn of_surface(surface: SurfaceCode) -> Option<Self> {
        let (c1, c2, c3) = match surface {
            SurfaceCode::DryAsphalt => (1.2801, 23.99, 0.52),
            SurfaceCode::DryCobblestone => (1.3713, 6.4565, 0.6691),
            SurfaceCode::WetAsphalt => (0.857, 33.822, 0.347),
            SurfaceCode::Snow => (0.1946, 94.129, 0.0646),
            SurfaceCode::WetCobblestone => (0.4004, 33.708, 0.1204),
            SurfaceCode::DryConcrete => (1.1973, 25.168, 0.5373),
            SurfaceCode::Custom => return None,
        };
        Some(Self::Burckhardt { c1, c2, c3 })
    }

    /// Checks that the parameters describe a curve with one interior peak.
    pub fn validated(self) -> Result<Self, FrictionError> {
        match self {
            Self::Burckhardt { c1, c2, c3 } => {
                let ok = [c1, c2, c3].iter().all(|x| x.is_finite())
                    && c1 > 0.0
                    && c2 > 0.0
                    && c3 >= 0.0
                    && (c3 == 0.0 || {
                        let slip = (c1 * c2 / c3).ln() / c2;
                        slip > 0.0 && slip < 1.0
                    });
                if ok {
                    Ok(self)
                } else {
                    Err(FrictionError::Burckhardt { c1, c2, c3 })
                }
            }
            Self::Pacejka { b, c, d, e } => {
                let ok = [b, c, d, e].iter().all(|x| x.is_finite())
                    && b > 0.0
                    && c > 0.0
                    && d > 0.0
                    && e < 1.0;
                if ok {
                    Ok(self)
                } else {
                    Err(FrictionError::Pacejka { b, c, d, e })
                }
            }
        }
    }

    /// Friction coefficient at slip λ; odd in λ so a wheel spinning faster than the ground
    /// (λ < 0) pushes instead of braking.
    #[inline]
    pub fn mu(&self, slip: f64) -> f64 {
        self.curve(slip.abs()).copysign(slip)
    }

    /// The curve's formula at slip s ≥ 0, sign and all (negative where a curve falls below
    /// zero, which [`Friction::mu`] folds back up).
    #[inline]
    fn curve(&self, s: f64) -> f64 {
        match *self {
            Self::Burckhardt { c1, c2, c3 } => c1 * (1.0 - (-c2 * s).exp()) - c3 * s,
            Self::Pacejka { b, c, d, e } => {
                let bs = b * s;
                d * (c * (bs - e * (bs - bs.atan())).atan()).sin()
            }
        }
    }

    /// The steepest slope dμ/dλ of the curve, reached at λ = 0; it sets the stiffness of the
    /// slip dynamics and so the integration step the plant needs.
    pub fn max_slope(&self) -> f64 {
        match *self {
            Self::Burckhardt { c1, c2, c3 } => (c1 * c2 - c3).abs(),
            Self::Pacejka { b, c, d, .. } => b * c * d,
        }
    }

    /// The peak: closed form for Burckhardt (λ* = ln(c1 c2 / c3) / c2), numeric for Pacejka.
    pub fn optimum(&self) -> Optimum {
        match *self {
            Self::Burckhardt { c1, c2, c3 } if c3 > 0.0 => {
                let slip = ((c1 * c2 / c3).ln() / c2).clamp(0.0, 1.0);
                Optimum {
                    slip,
                    friction: self.mu(slip),
                }
            }
            _ => numeric_argmax(|s| self.mu(s), 0.0, 1.0),
        }
    }

    /// The friction a locked wheel keeps (λ = 1), as a share of the peak μ*. Measured tyres keep
    /// most of their grip when they slide (the named surfaces 0.61–0.74); a curve whose share is
    /// 0 or less has a slip short of a lock at which the tyre bears no force at all, where a
    /// wheel with the brake off cannot spin back up (docs/physics.md#friction-curves). Taken
    /// from the formula itself: [`Friction::mu`] is odd in λ, so it folds a negative value up.
    pub fn locked_share(&self) -> f64 {
        self.curve(1.0) / self.optimum().friction
    }
}

/// Maximum of a function on [lo, hi] with one peak: a coarse grid finds the peak's bracket and
/// golden-section search narrows it to 1e-12.
pub fn numeric_argmax(f: impl Fn(f64) -> f64, lo: f64, hi: f64) -> Optimum {
    const GRID: usize = 200;
    let step = (hi - lo) / GRID as f64;
    let best = (0..=GRID)
        .map(|i| lo + step * i as f64)
        .max_by(|a, b| f(*a).total_cmp(&f(*b)))
        .unwrap_or(lo);
    let (mut a, mut b) = ((best - step).max(lo), (best + step).min(hi));
    let ratio = (5f64.sqrt() - 1.0) / 2.0;
    let mut c = b - ratio * (b - a);
    let mut d = a + ratio * (b - a);
    while b - a > 1e-12 {
        if f(c) > f(d) {
            b = d;
        } else {
            a = c;
        }
        c = b - ratio * (b - a);
        d = a + ratio * (b - a);
    }
    let slip = 0.5 * (a + b);
    Optimum {
        slip,
        friction: f(slip),
    }
}

/// The largest constant brake torque under which the wheel settles at a stable slip rather than
/// locking: in quasi-steady braking (λ̇ = 0) the wheel needs T = μ(λ) F_z (r + J (1 − λ) / (M r)),
/// and the peak of that over λ is the limit.
pub fn max_steady_torque_nm(vehicle: &crate::Vehicle, friction: &Friction) -> f64 {
    let torque = |slip: f64| {
        friction.mu(slip)
            * vehicle.normal_force_n
            * (vehicle.wheel_radius_m
                + vehicle.wheel_inertia_kgm2 * (1.0 - slip)
                    / (vehicle.mass_kg * vehicle.wheel_radius_m))
    };
    numeric_argmax(torque, 0.0, 1.0).friction
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute_force(friction: &Friction) -> Optimum {
        let n = 1_000_000;
        (0..=n)
            .map(|i| i as f64 / n as f64)
            .map(|slip| Optimum {
                slip,
                friction: friction.mu(slip),
            })
            .max_by(|a, b| a.friction.total_cmp(&b.friction))
            .unwrap()
    }

    #[test]
    fn closed_form_optimum_matches_numeric_argmax_on_every_surface() {
        for &surface in SurfaceCode::ALL {
            let Some(friction) = Friction::of_surface(surface) else {
                continue;
            };
            let closed = friction.optimum();
            let numeric = brute_force(&friction);
            assert!(
                (closed.slip - numeric.slip).abs() <= 1e-4,
                "{surface}: λ* {} vs {}",
                closed.slip,
                numeric.slip
            );
            assert!(
                (closed.friction - numeric.friction).abs() <= 1e-4,
                "{surface}: μ* {} vs {}",
                closed.friction,
                numeric.friction
            );
            // μ* = c1 − c3/c2 − c3 λ* (docs/physics.md#optimum).
            let Friction::Burckhardt { c1, c2, c3 } = friction else {
                unreachable!()
            };
            assert!((closed.friction - (c1 - c3 / c2 - c3 * closed.slip)).abs() < 1e-12);
        }
    }

    #[test]
    fn reference_surfaces_have_the_tabulated_optimum() {
        for (surface, slip, mu) in [
            (SurfaceCode::DryAsphalt, 0.170, 1.170),
            (SurfaceCode::WetAsphalt, 0.131, 0.801),
            (SurfaceCode::Snow, 0.060, 0.190),
        ] {
            let opt = Friction::of_surface(surface).unwrap().optimum();
            assert!((opt.slip - slip).abs() < 1e-3, "{surface}: {opt:?}");
            assert!((opt.friction - mu).abs() < 1e-3, "{surface}: {opt:?}");
        }
    }

    #[test]
    fn pacejka_optimum_is_the_numeric_peak() {
        let friction = Friction::Pacejka {
            b: 10.0,
            c: 1.9,
            d: 1.0,
            e: 0.97,
        }
        .validated()
        .unwrap();
        let opt = friction.optimum();
        let numeric = brute_force(&friction);
        assert!((opt.slip - numeric.slip).abs() <= 1e-4);
        assert!((opt.friction - numeric.friction).abs() <= 1e-6);
        assert!(
            friction.mu(opt.slip + 0.01) < opt.friction
                && friction.mu(opt.slip - 0.01) < opt.friction
        );
    }

    #[test]
    fn named_surfaces_keep_most_of_their_grip_locked_and_a_steep_curve_none() {
        for code in SurfaceCode::ALL {
            if let Some(f) = Friction::of_surface(*code) {
                let share = f.locked_share();
                assert!((0.5..=1.0).contains(&share), "{code:?}: {share}");
            }
        }
        // The runway of a sweep run that no estimator but the truth stopped on: by the formula
        // its friction is zero at a slip of 0.85 and negative beyond.
        let steep = Friction::Burckhardt {
            c1: 0.456,
            c2: 33.64,
            c3: 0.538,
        };
        assert!(steep.locked_share() < 0.0, "{}", steep.locked_share());
    }

    #[test]
    fn friction_is_odd_and_bad_parameters_are_refused() {
        let dry = Friction::of_surface(SurfaceCode::DryAsphalt).unwrap();
        assert_eq!(dry.mu(-0.1), -dry.mu(0.1));
        assert!(Friction::Burckhardt {
            c1: 1.0,
            c2: -3.0,
            c3: 0.1
        }
        .validated()
        .is_err());
        assert!(Friction::Burckhardt {
            c1: f64::NAN,
            c2: 3.0,
            c3: 0.1
        }
        .validated()
        .is_err());
        assert!(Friction::Pacejka {
            b: 10.0,
            c: 1.9,
            d: 1.0,
            e: 1.5
        }
        .validated()
        .is_err());
    }
}
