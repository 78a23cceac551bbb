//! Brake controller (docs/controller.md#pi-slip-law): PI on slip (paper eq. 22) with back-calculation anti-windup,
//! output saturation and an actuator lag, or a constant torque in open loop. When the estimate
//! is stale or invalid it tracks a conservative set point instead and says so.

use slipstream_schemas::{Command, Estimate, LoopMode, Measurement};
use slipstream_vehicle::{MeasurementGuard, Vehicle};

/// Length of one tick [s].
const TICK_S: f64 = 1e-3;

/// Gains and actuator of the PI slip controller.
#[derive(serde::Serialize, Debug, Clone, Copy, PartialEq)]
pub struct ControllerProfile {
    pub name: &'static str,
    /// Proportional gain K_P on the slip error.
    pub kp: f64,
    /// Integral gain K_I.
    pub ki: f64,
    /// Back-calculation gain of the anti-windup.
    pub kb: f64,
    /// Saturation of the normalised output.
    pub output_min: f64,
    pub output_max: f64,
    /// Added to the saturated output before it is scaled by the brake's torque.
    pub output_offset: f64,
    /// Time constant of the actuator lag 1 / (τ s + 1) [s].
    pub actuator_tau_s: f64,
}

impl ControllerProfile {
    /// The authors' gains.
    pub const AUTHORS: Self = Self {
        name: "authors",
        kp: 0.5,
        ki: 20.0,
        kb: 5.0,
        output_min: -0.5,
        output_max: 0.5,
        output_offset: 0.5,
        actuator_tau_s: 0.04,
    };
    /// Same structure, gains chosen by measurement: the stops with the true λ* as set point come
    /// closest to the ideal (see `tests/closed_loop.rs`).
    pub const TUNED: Self = Self {
        name: "tuned",
        kp: 1.0,
        ki: 10.0,
        ..Self::AUTHORS
    };
    /// The profile used unless another is asked for.
    pub const DEFAULT: Self = Self::TUNED;
    /// Every named profile.
    pub const ALL: &'static [Self] = &[Self::TUNED, Self::AUTHORS];

    /// The profile of a name; the error lists the names.
    pub fn from_name(name: &str) -> Result<Self, ControllerError> {
        Self::ALL
            .iter()
            .find(|p| p.name == name)
            .copied()
            .ok_or_else(|| ControllerError::UnknownProfile {
                name: name.to_owned(),
                valid: Self::ALL
                    .iter()
                    .map(|p| p.name)
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }
}

/// Everything that defines a controller.
#[derive(serde::Serialize, Debug, Clone, Copy, PartialEq)]
pub struct ControllerConfig {
    pub profile: ControllerProfile,
    pub mode: LoopMode,
    /// Constant torque of open loop [N·m].
    pub open_loop_torque_nm: f64,
    /// Set point tracked when the estimate is stale or invalid: low enough to hold on snow.
    pub fallback_slip: f64,
    /// An estimate older than this many ticks is stale.
    pub max_estimate_age_ticks: u64,
    /// Wheel radius, to compute the measured slip [m].
    pub wheel_radius_m: f64,
    /// Torque of a normalised output of 1: the brake's capacity [N·m].
    pub max_torque_nm: f64,
    /// The vehicle, for the plausibility check of measurements ([`MeasurementGuard`]); without
    /// it only non-finite readings and a speed ≤ 0 are caught.
    pub vehicle: Option<Vehicle>,
    /// The anti-lock guard (closed loop only); `None` gives the paper's plain PI.
    pub anti_lock: Option<AntiLock>,
    /// The cautious set point: λ_ref = λ̂* − k·σ, k this (0: track λ̂* itself).
    pub caution: Caution,
}

/// How far the set point backs off the estimate by its uncertainty (docs/controller.md#cautious-set-point):
/// λ_ref = λ̂* − k·σ, never below `min_share` of λ̂*. The friction curve falls much faster past
/// its peak than before it, so a set point a little short of the peak costs little grip and
/// one past it costs much.
#[derive(serde::Serialize, Debug, Clone, Copy, PartialEq)]
pub struct Caution {
    /// k: standard deviations of λ̂* to back off.
    pub k: f64,
    /// The set point never backs off below this share of λ̂*.
    pub min_share: f64,
}

impl Caution {
    /// Tracks λ̂* itself.
    pub const NONE: Self = Self {
        k: 0.0,
        min_share: 0.5,
    };

    /// The set point for estimate `optimal_slip` with uncertainty `sigma` (NaN: none).
    pub fn set_point(&self, optimal_slip: f64, sigma: f64) -> f64 {
        if !(self.k > 0.0 && sigma.is_finite() && sigma > 0.0) {
            return optimal_slip;
        }
        (optimal_slip - self.k * sigma).max(self.min_share * optimal_slip)
    }
}

/// The anti-lock guard (docs/controller.md#anti-lock-guard): what a real anti-skid system does
/// when a wheel starts to lock. It watches the measured slip and the wheel's friction torque
/// (from the wheel equation: r F_x = J ω̇ + T_b) and, at the onset of a lock, releases the
/// brake, holds it at the torque the runway was seen to bear, and resumes tracking once the
/// wheel has spun back up to the set point.
#[derive(serde::Serialize, Debug, Clone, Copy, PartialEq)]
pub struct AntiLock {
    /// Onset of a lock: the slip is this far above the set point …
    pub slip_margin: f64,
    /// … and rising at least this fast [1/s].
    pub slip_rate_per_s: f64,
    /// A slip above this releases whatever its rate.
    pub slip_limit: f64,
    /// When the wheel has recovered, the PI resumes from this share of the friction torque the
    /// runway bears at that moment.
    pub resume_share: f64,
    /// The wheel has recovered once its slip is back at the set point and at most this. A
    /// release means the runway lost grip, and a slipperier runway peaks at a lower slip than
    /// the set point found on the grippier one: resuming below that peak lets the slip climb
    /// through it, where the estimator sees the new curve turn, instead of restarting the PI
    /// on the new curve's falling side (docs/controller.md#anti-lock-guard).
    pub resume_slip_max: f64,
}

impl AntiLock {
    pub const DEFAULT: Self = Self {
        slip_margin: 0.08,
        slip_rate_per_s: 12.0,
        slip_limit: 0.8,
        resume_share: 0.9,
        resume_slip_max: 0.08,
    };
}

impl ControllerConfig {
    pub const DEFAULT_FALLBACK_SLIP: f64 = 0.05;
    pub const DEFAULT_MAX_ESTIMATE_AGE_TICKS: u64 = 5;

    /// Closed loop with the default profile.
    pub fn closed_loop(wheel_radius_m: f64, max_torque_nm: f64) -> Self {
        Self {
            profile: ControllerProfile::DEFAULT,
            mode: LoopMode::Closed,
            open_loop_torque_nm: 0.0,
            fallback_slip: Self::DEFAULT_FALLBACK_SLIP,
            max_estimate_age_ticks: Self::DEFAULT_MAX_ESTIMATE_AGE_TICKS,
            wheel_radius_m,
            max_torque_nm,
            vehicle: None,
            anti_lock: Some(AntiLock::DEFAULT),
            caution: Caution::NONE,
        }
    }

    /// Open loop with a constant torque.
    pub fn open_loop(wheel_radius_m: f64, max_torque_nm: f64, torque_nm: f64) -> Self {
        Self {
            mode: LoopMode::Open,
            open_loop_torque_nm: torque_nm,
            ..Self::closed_loop(wheel_radius_m, max_torque_nm)
        }
    }
}

/// A controller configuration that cannot work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControllerError {
    #[error("unknown controller profile `{name}`; valid: {valid}")]
    UnknownProfile { name: String, valid: String },
    #[error("controller setting `{field}` = {value} is out of range: {expected}")]
    OutOfRange {
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
}

/// Why the controller is not tracking the estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FallbackReason {
    /// No estimate has arrived yet.
    NoEstimate,
    /// The newest estimate is older than the allowed age.
    Stale { age_ticks: u64 },
    /// The estimator flagged its estimate invalid or it is not a slip.
    Invalid,
    /// The measurement gives no usable slip.
    BadMeasurement,
}

/// Why the anti-lock guard released the brake.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReleaseCause {
    /// The slip rose fast past the set point: a lock starting.
    LockOnset,
    /// The slip went past the guard's limit.
    SlipLimit,
    /// The estimator asked for it (the `oracle` reference).
    Requested,
}

/// A change worth logging.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ControllerEvent {
    FallbackEntered(FallbackReason),
    FallbackLeft,
    /// The anti-lock guard released the brake (slip as measured).
    Released {
        cause: ReleaseCause,
        slip: f64,
    },
    /// The wheel recovered and the controller tracks again, after `ticks` released.
    Resumed {
        ticks: u64,
    },
}

/// What the anti-lock guard asks of the PI at a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Guard {
    /// Let it track.
    Track,
    /// The brake off while the wheel spins back up.
    BrakeOff,
    /// Track again, starting from this torque [N·m].
    ResumeFrom(f64),
}

/// The anti-lock guard's state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Release {
    /// Ticks since the release.
    ticks: u64,
}

/// The controller's answer at a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerOutput {
    pub command: Command,
    /// Set when the controller entered or left its fallback this tick.
    pub event: Option<ControllerEvent>,
}

impl ControllerConfig {
    /// Every gain, limit and setting finite and in its range, or the first that is not.
    pub fn validate(&self) -> Result<(), ControllerError> {
        let p = &self.profile;
        let mut checks = vec![
            ("kp", p.kp, p.kp >= 0.0, "≥ 0"),
            ("ki", p.ki, p.ki >= 0.0, "≥ 0"),
            ("kb", p.kb, p.kb >= 0.0, "≥ 0"),
            (
                "actuator_tau_s",
                p.actuator_tau_s,
                p.actuator_tau_s > 0.0,
                "> 0",
            ),
            (
                "output_max",
                p.output_max,
                p.output_max > p.output_min,
                "above output_min",
            ),
            (
                "fallback_slip",
                self.fallback_slip,
                self.fallback_slip > 0.0 && self.fallback_slip < 1.0,
                "in (0, 1)",
            ),
            ("caution k", self.caution.k, self.caution.k >= 0.0, "≥ 0"),
        ];
        if let Some(guard) = self.anti_lock {
            checks.push((
                "anti-lock slip_margin",
                guard.slip_margin,
                guard.slip_margin > 0.0,
                "> 0",
            ));
            checks.push((
                "anti-lock resume_share",
                guard.resume_share,
                (0.0..=1.0).contains(&guard.resume_share),
                "in [0, 1]",
            ));
            checks.push((
                "anti-lock resume_slip_max",
                guard.resume_slip_max,
                guard.resume_slip_max > 0.0 && guard.resume_slip_max < 1.0,
                "in (0, 1)",
            ));
        }
        checks.extend([
            (
                "open_loop_torque_nm",
                self.open_loop_torque_nm,
                self.open_loop_torque_nm >= 0.0,
                "≥ 0",
            ),
            (
                "wheel_radius_m",
                self.wheel_radius_m,
                self.wheel_radius_m > 0.0,
                "> 0",
            ),
            (
                "max_torque_nm",
                self.max_torque_nm,
                self.max_torque_nm > 0.0,
                "> 0",
            ),
        ]);
        match checks
            .into_iter()
            .find(|&(_, value, ok, _)| !(ok && value.is_finite()))
        {
            Some((field, value, _, expected)) => Err(ControllerError::OutOfRange {
                field,
                value,
                expected,
            }),
            None => Ok(()),
        }
    }
}

/// The brake controller.
#[derive(Debug, Clone)]
pub struct SlipController {
    config: ControllerConfig,
    integrator: f64,
    torque_nm: f64,
    actuator_alpha: f64,
    in_fallback: bool,
    guard: Option<MeasurementGuard>,
    /// While the anti-lock guard holds the brake off.
    release: Option<Release>,
    releases: u32,
    /// Last tick's measured slip and wheel speed, for their rates.
    last: Option<(f64, f64)>,
}

impl SlipController {
    pub fn new(config: ControllerConfig) -> Result<Self, ControllerError> {
        config.validate()?;
        let p = &config.profile;
        Ok(Self {
            actuator_alpha: 1.0 - (-TICK_S / p.actuator_tau_s).exp(),
            config,
            integrator: 0.0,
            torque_nm: 0.0,
            in_fallback: false,
            guard: config
                .vehicle
                .map(|v| MeasurementGuard::new(&v, Self::MIN_SPEED_MPS)),
            release: None,
            releases: 0,
            last: None,
        })
    }

    /// Below this ground speed the measured slip means nothing.
    pub const MIN_SPEED_MPS: f64 = 1.0;

    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    /// The set point for this tick: the estimate's, or the conservative fallback with why;
    /// and the tick of the estimate used (0 without one).
    fn set_point(
        &self,
        measurement: &Measurement,
        estimate: Option<&Estimate>,
    ) -> (f64, u64, Option<FallbackReason>) {
        let fallback = self.config.fallback_slip;
        let Some(e) = estimate else {
            return (fallback, 0, Some(FallbackReason::NoEstimate));
        };
        let age_ticks = measurement.tick.saturating_sub(e.tick);
        if age_ticks > self.config.max_estimate_age_ticks {
            return (fallback, e.tick, Some(FallbackReason::Stale { age_ticks }));
        }
        // The slip the estimator asks for: its λ̂* but for a variant that excites the curve.
        match e.target() {
            Some(target) => (self.config.caution.set_point(target, e.sigma), e.tick, None),
            None => (fallback, e.tick, Some(FallbackReason::Invalid)),
        }
    }

    /// The anti-lock guard for this tick: what it asks of the PI, and the event if it released
    /// or resumed.
    fn anti_lock(
        &mut self,
        measurement: &Measurement,
        slip: Option<f64>,
        set_point: f64,
        requested: bool,
    ) -> (Guard, Option<ControllerEvent>) {
        let (Some(guard), Some(slip), LoopMode::Closed) =
            (self.config.anti_lock, slip, self.config.mode)
        else {
            self.last = None;
            return (Guard::Track, None);
        };
        let omega = measurement.wheel_speed_radps;
        let (slip_rate, omega_rate) = match self.last {
            Some((s, w)) => ((slip - s) / TICK_S, (omega - w) / TICK_S),
            None => (0.0, 0.0),
        };
        self.last = Some((slip, omega));
        // The wheel equation J ω̇ = r F_x − T_b: the torque the runway bears at this slip.
        let friction_nm = self.config.vehicle.map_or(f64::NAN, |v| {
            (v.wheel_inertia_kgm2 * omega_rate + measurement.torque_nm).max(0.0)
        });
        if let Some(release) = &mut self.release {
            release.ticks += 1;
            // Recovered: the wheel has spun back up to the set point, and below the peak of
            // a slipperier runway. The PI takes over from the torque the runway bears there,
            // which is what holds the slip.
            if slip <= set_point.min(guard.resume_slip_max) {
                let ticks = release.ticks;
                self.release = None;
                let resume_nm = guard.resume_share * friction_nm;
                let next = if resume_nm.is_finite() {
                    Guard::ResumeFrom(resume_nm)
                } else {
                    Guard::Track
                };
                return (next, Some(ControllerEvent::Resumed { ticks }));
            }
            // The tyre's force is set by its slip, not by the brake: with the brake off the
            // wheel spins up fastest and gets back to a slip that grips soonest.
            return (Guard::BrakeOff, None);
        }
        let cause = if requested {
            Some(ReleaseCause::Requested)
        } else if slip > guard.slip_limit.max(set_point + guard.slip_margin) {
            Some(ReleaseCause::SlipLimit)
        } else if slip > set_point + guard.slip_margin && slip_rate > guard.slip_rate_per_s
            // A wheel decelerating this hard is locking: no need to wait for the margin.
            || slip > set_point + 0.25 * guard.slip_margin && slip_rate > 1.5 * guard.slip_rate_per_s
        {
            Some(ReleaseCause::LockOnset)
        } else {
            None
        };
        let Some(cause) = cause else {
            return (Guard::Track, None);
        };
        self.release = Some(Release { ticks: 0 });
        self.releases += 1;
        (
            Guard::BrakeOff,
            Some(ControllerEvent::Released { cause, slip }),
        )
    }

    /// The slip error and the torque demanded: the PI law with back-calculation anti-windup
    /// in closed loop (the integrator held while there is no slip to regulate), the constant
    /// torque in open loop.
    fn regulate(&mut self, set_point: f64, slip: Option<f64>) -> (f64, f64) {
        let p = self.config.profile;
        match (self.config.mode, slip) {
            (LoopMode::Open, _) => (
                slip.map_or(0.0, |slip| set_point - slip),
                self.config.open_loop_torque_nm,
            ),
            (LoopMode::Closed, None) => {
                let output = self.integrator.clamp(p.output_min, p.output_max);
                (0.0, (output + p.output_offset) * self.config.max_torque_nm)
            }
            (LoopMode::Closed, Some(slip)) => {
                let error = set_point - slip;
                let output = p.kp * error + self.integrator;
                let saturated = output.clamp(p.output_min, p.output_max);
                // Back-calculation: the integrator unwinds by how far the output is saturated.
                self.integrator += TICK_S * (p.ki * error + p.kb * (saturated - output));
                (
                    error,
                    (saturated + p.output_offset) * self.config.max_torque_nm,
                )
            }
        }
    }

    pub fn step(
        &mut self,
        measurement: &Measurement,
        estimate: Option<&Estimate>,
    ) -> ControllerOutput {
        let slip = 1.0
            - self.config.wheel_radius_m * measurement.wheel_speed_radps / measurement.speed_mps;
        let plausible = self
            .guard
            .as_mut()
            .is_none_or(|g| g.check(measurement).is_ok());
        let slip_ok = plausible && slip.is_finite() && measurement.speed_mps > 0.0;

        let (set_point, estimate_tick, mut fallback) = self.set_point(measurement, estimate);
        if !slip_ok {
            fallback = Some(FallbackReason::BadMeasurement);
        }
        let measured = slip_ok.then_some(slip);
        let requested = estimate.is_some_and(|e| e.release != 0);
        let (held, guard_event) = self.anti_lock(measurement, measured, set_point, requested);

        let p = self.config.profile;
        // The integrator that makes the PI's output `torque_nm` at this error (bumpless).
        let error = set_point - slip;
        let integrator_for =
            |torque_nm: f64| torque_nm / self.config.max_torque_nm - p.output_offset - p.kp * error;
        let (slip_error, demand_nm) = match held {
            // Released: the brake off, the integrator following so the PI could take over.
            Guard::BrakeOff => {
                self.integrator = integrator_for(0.0);
                (error, 0.0)
            }
            // Resumed: the PI starts from the torque the guard hands it.
            Guard::ResumeFrom(torque_nm) => {
                self.integrator = integrator_for(torque_nm);
                self.regulate(set_point, measured)
            }
            Guard::Track => self.regulate(set_point, measured),
        };
        self.torque_nm += self.actuator_alpha * (demand_nm - self.torque_nm);

        let event = match (fallback, self.in_fallback) {
            _ if guard_event.is_some() => guard_event,
            (Some(reason), false) => Some(ControllerEvent::FallbackEntered(reason)),
            (None, true) => Some(ControllerEvent::FallbackLeft),
            _ => None,
        };
        // Open loop never tracks the estimate, so missing estimates are not a fallback there.
        let fallback_active = fallback.is_some() && self.config.mode == LoopMode::Closed;
        self.in_fallback = fallback.is_some();
        ControllerOutput {
            command: Command {
                tick: measurement.tick,
                t_ns: measurement.t_ns,
                estimate_tick,
                torque_nm: self.torque_nm,
                set_point,
                slip_error,
                integrator: self.integrator,
                compute_ns: 0,
                run_delay_ns: 0,
                fallback: u32::from(fallback_active),
                open_loop: u32::from(self.config.mode == LoopMode::Open),
                releasing: u32::from(held == Guard::BrakeOff),
                releases: self.releases,
            },
            event: if self.config.mode == LoopMode::Closed {
                event
            } else {
                None
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn measurement(tick: u64, slip: f64) -> Measurement {
        Measurement {
            tick,
            t_ns: tick * 1_000_000,
            speed_mps: 50.0,
            wheel_speed_radps: 50.0 * (1.0 - slip) / 0.3,
            torque_nm: 0.0,
        }
    }

    fn estimate(tick: u64, optimal_slip: f64) -> Estimate {
        Estimate {
            tick,
            optimal_slip,
            target_slip: optimal_slip,
            valid: 1,
            ..Estimate::default()
        }
    }

    #[test]
    fn the_controller_holds_the_slip_the_estimate_asks_for() {
        let mut c = SlipController::new(ControllerConfig::closed_loop(0.3, 3764.0)).unwrap();
        let asked = Estimate {
            target_slip: 0.2,
            ..estimate(0, 0.1)
        };
        let out = c.step(&measurement(0, 0.05), Some(&asked));
        assert_eq!((out.command.set_point, out.command.fallback), (0.2, 0));
        // A target outside (0, 1) is no set point, whatever the answer.
        let unusable = Estimate {
            target_slip: f64::NAN,
            ..estimate(1, 0.1)
        };
        let out = c.step(&measurement(1, 0.05), Some(&unusable));
        assert_eq!(out.command.fallback, 1);
        assert_eq!(out.command.set_point, c.config().fallback_slip);
    }

    #[test]
    fn saturates_and_does_not_wind_up() {
        let mut c = SlipController::new(ControllerConfig::closed_loop(0.3, 3764.0)).unwrap();
        // Slip far below the set point for a long time: output saturates at the top.
        for k in 0..5000 {
            c.step(&measurement(k, 0.0), Some(&estimate(k, 0.9)));
        }
        let out = c.step(&measurement(5000, 0.0), Some(&estimate(5000, 0.9)));
        assert!((out.command.torque_nm - 3764.0).abs() < 1e-6, "{out:?}");
        // The integrator settles where back-calculation balances the error,
        // I = u_max − K_P e + K_I e / K_b, instead of growing to K_I e t = 45 over 5 s.
        let p = ControllerProfile::DEFAULT;
        let balance = p.output_max - p.kp * 0.9 + p.ki * 0.9 / p.kb;
        assert!((out.command.integrator - balance).abs() < 1e-6, "{out:?}");
        // Once the error reverses the torque comes down within 0.6 s; a wound-up integrator
        // (45) would hold it up for over 5 s.
        for k in 5001..5600 {
            c.step(&measurement(k, 0.9), Some(&estimate(k, 0.1)));
        }
        let out = c.step(&measurement(5600, 0.9), Some(&estimate(5600, 0.1)));
        assert!(out.command.torque_nm < 10.0, "{out:?}");
    }

    #[test]
    fn stale_or_invalid_estimates_fall_back_and_say_so() {
        let mut c = SlipController::new(ControllerConfig::closed_loop(0.3, 3764.0)).unwrap();
        let out = c.step(&measurement(0, 0.0), None);
        assert_eq!(
            out.event,
            Some(ControllerEvent::FallbackEntered(FallbackReason::NoEstimate))
        );
        assert_eq!(out.command.fallback, 1);
        assert_eq!(
            out.command.set_point,
            ControllerConfig::DEFAULT_FALLBACK_SLIP
        );
        let out = c.step(&measurement(1, 0.0), Some(&estimate(1, 0.17)));
        assert_eq!(out.event, Some(ControllerEvent::FallbackLeft));
        assert_eq!((out.command.fallback, out.command.set_point), (0, 0.17));
        let out = c.step(&measurement(7, 0.0), Some(&estimate(1, 0.17)));
        assert_eq!(
            out.event,
            Some(ControllerEvent::FallbackEntered(FallbackReason::Stale {
                age_ticks: 6
            }))
        );
        let mut bad = estimate(8, 0.17);
        bad.valid = 0;
        let out = c.step(&measurement(8, 0.0), Some(&bad));
        assert_eq!((out.command.fallback, out.event), (1, None));
        let nan = estimate(9, f64::NAN);
        let out = c.step(&measurement(9, 0.0), Some(&nan));
        assert!(
            out.command.torque_nm.is_finite()
                && out.command.set_point == ControllerConfig::DEFAULT_FALLBACK_SLIP
        );
    }

    #[test]
    fn open_loop_applies_the_constant_torque_through_the_actuator() {
        let mut c = SlipController::new(ControllerConfig::open_loop(0.3, 3764.0, 2000.0)).unwrap();
        let first = c.step(&measurement(0, 0.0), None).command;
        assert!(
            first.torque_nm > 0.0 && first.torque_nm < 100.0,
            "{first:?}"
        );
        let mut last = first;
        for k in 1..400 {
            last = c.step(&measurement(k, 0.0), None).command;
        }
        assert!((last.torque_nm - 2000.0).abs() < 1.0, "{last:?}");
        assert_eq!((last.open_loop, last.fallback), (1, 0));
    }

    #[test]
    fn after_a_release_tracking_resumes_below_a_slipperier_runways_peak() {
        let mut c = SlipController::new(ControllerConfig::closed_loop(0.3, 3764.0)).unwrap();
        let mut step = |k: u64, slip: f64| c.step(&measurement(k, slip), Some(&estimate(k, 0.17)));
        for k in 0..100 {
            step(k, 0.17);
        }
        // The slip leaps past the set point: a lock starting.
        let out = step(100, 0.5);
        assert!(matches!(out.event, Some(ControllerEvent::Released { .. })));
        assert_eq!(
            (out.command.releasing, out.command.torque_nm < 3764.0),
            (1, true)
        );
        // Back below the set point of 0.17, but not yet below 0.08: the brake stays off.
        let out = step(101, 0.12);
        assert_eq!((out.command.releasing, out.event), (1, None));
        let out = step(102, 0.07);
        assert_eq!(out.command.releasing, 0);
        assert_eq!(out.event, Some(ControllerEvent::Resumed { ticks: 2 }));
    }

    #[test]
    fn bad_settings_are_refused() {
        let mut cfg = ControllerConfig::closed_loop(0.3, 3764.0);
        cfg.fallback_slip = 1.5;
        assert!(matches!(
            SlipController::new(cfg),
            Err(ControllerError::OutOfRange {
                field: "fallback_slip",
                ..
            })
        ));
        let mut cfg = ControllerConfig::closed_loop(0.3, 3764.0);
        cfg.anti_lock = Some(AntiLock {
            resume_slip_max: 0.0,
            ..AntiLock::DEFAULT
        });
        assert!(matches!(
            SlipController::new(cfg),
            Err(ControllerError::OutOfRange {
                field: "anti-lock resume_slip_max",
                ..
            })
        ));
        assert!(ControllerProfile::from_name("aggressive")
            .unwrap_err()
            .to_string()
            .contains("tuned, authors"));
    }
}
