//! Sensor faults a scenario injects into the measurements (the truth is untouched). The
//! plausibility check that rejects them lives in `slipstream-vehicle`, shared with the estimator
//! and the controller.

use slipstream_schemas::Measurement;
pub use slipstream_vehicle::Signal;

/// What a fault does to its reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultKind {
    /// The reading is NaN.
    Nan,
    /// The reading is +∞ (`true`) or −∞.
    Infinite { positive: bool },
    /// The reading is 0.
    Zero,
    /// The reading is minus its true value.
    Negative,
    /// Speed and wheel speed repeat the last readings before the fault (a stuck sensor bus).
    Frozen,
    /// The reading is offset by this much (a jump where the fault starts, and back at its end).
    Offset(f64),
}

impl FaultKind {
    pub const NAMES: &'static str = "nan, inf, -inf, zero, negative, frozen, offset";
}

/// One fault over [start_s, end_s) of simulated time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorFault {
    pub kind: FaultKind,
    /// The reading hit (ignored by `Frozen`, which holds speed and wheel speed).
    pub signal: Signal,
    pub start_s: f64,
    pub end_s: f64,
}

/// Applies a scenario's faults to the measurements, tick by tick.
#[derive(Debug, Clone, Default)]
pub struct FaultInjector {
    faults: Vec<SensorFault>,
    /// The last measurement before a freeze, per fault.
    frozen: Vec<Option<Measurement>>,
    last: Option<Measurement>,
}

impl FaultInjector {
    pub fn new(faults: Vec<SensorFault>) -> Self {
        Self {
            frozen: vec![None; faults.len()],
            faults,
            last: None,
        }
    }

    /// Tick k's measurement as the faulty sensors report it at time `t_s`.
    pub fn apply(&mut self, t_s: f64, mut m: Measurement) -> Measurement {
        for (fault, frozen) in self.faults.iter().zip(&mut self.frozen) {
            if !(t_s >= fault.start_s && t_s < fault.end_s) {
                *frozen = None;
                continue;
            }
            match fault.kind {
                FaultKind::Nan => *fault.signal.of(&mut m) = f64::NAN,
                FaultKind::Infinite { positive } => {
                    *fault.signal.of(&mut m) = if positive {
                        f64::INFINITY
                    } else {
                        f64::NEG_INFINITY
                    }
                }
                FaultKind::Zero => *fault.signal.of(&mut m) = 0.0,
                FaultKind::Negative => {
                    let v = fault.signal.of(&mut m);
                    *v = -*v;
                }
                FaultKind::Offset(offset) => *fault.signal.of(&mut m) += offset,
                FaultKind::Frozen => {
                    let held = *frozen.get_or_insert(self.last.unwrap_or(m));
                    m.speed_mps = held.speed_mps;
                    m.wheel_speed_radps = held.wheel_speed_radps;
                }
            }
        }
        self.last = Some(m);
        m
    }
}
