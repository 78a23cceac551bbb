//! The six channels (docs/channels.md#the-six-topics).

use crate::sample;
#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

sample! {
    /// Noisy sensor readings the estimator and the controller work from.
    pub struct Measurement = "slipstream/msg/Measurement" on "/plant/measurement" {
        pub tick: u64 as "uint64",
        /// Simulated time since the run started.
        pub t_ns: u64 as "uint64",
        /// Measured ground speed v.
        pub speed_mps: f64 as "float64",
        /// Measured wheel speed ω.
        pub wheel_speed_radps: f64 as "float64",
        /// Brake torque applied over the interval that ended at this tick.
        pub torque_nm: f64 as "float64",
    }
}

sample! {
    /// Ground truth of the plant at a tick.
    pub struct Truth = "slipstream/msg/Truth" on "/plant/truth" {
        pub tick: u64 as "uint64",
        pub t_ns: u64 as "uint64",
        /// Distance travelled on the runway since touchdown.
        pub position_m: f64 as "float64",
        pub speed_mps: f64 as "float64",
        pub wheel_speed_radps: f64 as "float64",
        /// True slip λ = 1 − r ω / v.
        pub slip: f64 as "float64",
        /// True friction coefficient μ(λ) of the current surface.
        pub friction: f64 as "float64",
        /// Optimal slip λ* of the current surface.
        pub optimal_slip: f64 as "float64",
        /// Peak friction μ* of the current surface.
        pub optimal_friction: f64 as "float64",
        /// Brake torque applied over the interval that ended at this tick.
        pub torque_nm: f64 as "float64",
        /// [`SurfaceCode`](crate::SurfaceCode) of the current surface.
        pub surface: u32 as "uint32",
        /// 1 when the wheel is locked (slip ≥ 0.99), else 0.
        pub wheel_locked: u32 as "uint32",
    }
}

sample! {
    /// Output of the estimator at a tick.
    pub struct Estimate = "slipstream/msg/Estimate" on "/estimator/estimate" {
        pub tick: u64 as "uint64",
        pub t_ns: u64 as "uint64",
        /// Slip λ̂ reconstructed from the measurement.
        pub slip: f64 as "float64",
        /// Friction μ̂ reconstructed by the inverse model.
        pub friction: f64 as "float64",
        /// Optimal slip λ̂*: the estimator's answer, what its RMSE is computed over.
        pub optimal_slip: f64 as "float64",
        /// λ̂* before the output filter.
        pub raw_optimal_slip: f64 as "float64",
        /// Slip the estimator asks the controller to hold: `optimal_slip` itself for every
        /// variant but those that excite the curve to learn it (`fuse` adds its probe to its
        /// answer; docs/estimators.md#answer-and-target), after the same bounds and filter.
        pub target_slip: f64 as "float64",
        /// Uncertainty of λ̂*; NaN for variants without one.
        pub sigma: f64 as "float64",
        /// Time the estimator spent on this tick.
        pub compute_ns: u64 as "uint64",
        /// Time the estimator waited for a core while ready to run, so far [ns] (realtime; 0 in
        /// lockstep).
        pub run_delay_ns: u64 as "uint64",
        /// [`VariantCode`](crate::VariantCode) of the estimator.
        pub variant: u32 as "uint32",
        /// 1 when the estimate offers an answer (`optimal_slip`, and `target_slip` as the set
        /// point), else 0.
        pub valid: u32 as "uint32",
        /// 1 when the estimator asks the controller to release the brake now (the `oracle`
        /// reference, at the instant the runway loses grip), else 0.
        pub release: u32 as "uint32",
        /// 1 when the variant's λ̂*, or the slip it asked to hold, was past the plausible range,
        /// no runway's, and bounded to its end (docs/estimators.md#physical-sanity), else 0.
        pub implausible: u32 as "uint32",
    }
}

sample! {
    /// Brake command of the controller at a tick.
    pub struct Command = "slipstream/msg/Command" on "/controller/command" {
        pub tick: u64 as "uint64",
        pub t_ns: u64 as "uint64",
        /// Tick of the estimate the command was computed from.
        pub estimate_tick: u64 as "uint64",
        /// Brake torque to apply over the next tick (after the actuator lag).
        pub torque_nm: f64 as "float64",
        /// Slip set point the controller tracked.
        pub set_point: f64 as "float64",
        /// Set point minus measured slip.
        pub slip_error: f64 as "float64",
        /// State of the PI integrator.
        pub integrator: f64 as "float64",
        /// Time the controller spent on this tick (realtime; 0 in lockstep and `sim`).
        pub compute_ns: u64 as "uint64",
        /// Time the controller waited for a core while ready to run, so far [ns] (realtime; 0 in
        /// lockstep).
        pub run_delay_ns: u64 as "uint64",
        /// 1 when the controller fell back to its conservative set point, else 0.
        pub fallback: u32 as "uint32",
        /// 1 in open loop (constant torque), 0 in closed loop.
        pub open_loop: u32 as "uint32",
        /// 1 while the anti-lock guard holds the brake off (docs/controller.md#anti-lock-guard).
        pub releasing: u32 as "uint32",
        /// Releases of the anti-lock guard so far in the run.
        pub releases: u32 as "uint32",
    }
}

sample! {
    /// Timing of one tick of the stack, published by the plant.
    pub struct Timing = "slipstream/msg/Timing" on "/stack/timing" {
        pub tick: u64 as "uint64",
        pub t_ns: u64 as "uint64",
        /// Wall time from publishing measurement k to receiving command k.
        pub loop_latency_ns: u64 as "uint64",
        /// Deadline misses since the run started, this tick included.
        pub deadline_misses: u64 as "uint64",
        /// Overruns since the run started: ticks that started a period or more late.
        pub overruns: u64 as "uint64",
        /// When this tick follows an overrun: how late the tick after the stall started [ns];
        /// 0 otherwise.
        pub overrun_ns: u64 as "uint64",
        /// Ticks skipped (integrated with the command held, not published) just before this
        /// one, by the `skip` overrun policy.
        pub skipped_ticks: u64 as "uint64",
        /// Time the plant waited for a core while ready to run, so far [ns] (realtime; 0 in
        /// lockstep).
        pub run_delay_ns: u64 as "uint64",
        /// 1 when command k missed its deadline and the previous one was held.
        pub deadline_missed: u32 as "uint32",
        /// 1 in realtime mode, 0 in lockstep.
        pub realtime: u32 as "uint32",
    }
}

/// Bytes of text a [`Log`] sample holds.
pub const LOG_TEXT_CAPACITY: usize = 244;

sample! {
    /// An event or fault, as text.
    pub struct Log = "slipstream/msg/Log" on "/stack/log" {
        pub tick: u64 as "uint64",
        pub t_ns: u64 as "uint64",
        /// Bytes of `text` in use.
        pub text_len: u16 as "uint16",
        /// [`LogLevel`](crate::LogLevel).
        pub level: u8 as "uint8",
        /// [`Role`](crate::Role) of the process that logged it.
        pub source: u8 as "uint8",
        /// UTF-8 text, `text_len` bytes used.
        pub text: [u8; LOG_TEXT_CAPACITY] as "uint8[244]",
    }
}

impl Estimate {
    /// λ̂* where the estimate offers one (valid and finite), else `fallback` (what the
    /// controller then runs on). What the RMSE of a run is computed over.
    #[inline]
    pub fn optimal_slip_or(&self, fallback: f64) -> f64 {
        if self.valid != 0 && self.optimal_slip.is_finite() {
            self.optimal_slip
        } else {
            fallback
        }
    }

    /// The slip the estimate asks the controller to hold, where it offers one (valid, finite
    /// and inside (0, 1)).
    #[inline]
    pub fn target(&self) -> Option<f64> {
        (self.valid != 0 && self.target_slip > 0.0 && self.target_slip < 1.0)
            .then_some(self.target_slip)
    }
}

impl Log {
    /// A log sample; text beyond the capacity is cut at a character boundary.
    pub fn new(
        tick: u64,
        t_ns: u64,
        level: crate::LogLevel,
        source: crate::Role,
        text: &str,
    ) -> Self {
        let mut end = text.len().min(LOG_TEXT_CAPACITY);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        let mut sample = Self {
            tick,
            t_ns,
            level: level as u8,
            source: source as u8,
            ..Self::default()
        };
        sample.text[..end].copy_from_slice(&text.as_bytes()[..end]);
        sample.text_len = end as u16;
        sample
    }

    /// A log sample whose text is formatted straight into the sample, without allocating:
    /// what the 1 kHz loops use (`Log::format(k, t, level, role, format_args!(…))`). Text
    /// beyond the capacity is cut at a character boundary.
    pub fn format(
        tick: u64,
        t_ns: u64,
        level: crate::LogLevel,
        source: crate::Role,
        args: std::fmt::Arguments<'_>,
    ) -> Self {
        struct Fill<'a> {
            text: &'a mut [u8; LOG_TEXT_CAPACITY],
            len: usize,
        }
        impl std::fmt::Write for Fill<'_> {
            fn write_str(&mut self, s: &str) -> std::fmt::Result {
                let room = LOG_TEXT_CAPACITY - self.len;
                let mut end = s.len().min(room);
                while !s.is_char_boundary(end) {
                    end -= 1;
                }
                self.text[self.len..self.len + end].copy_from_slice(&s.as_bytes()[..end]);
                self.len += end;
                if end < s.len() {
                    Err(std::fmt::Error)
                } else {
                    Ok(())
                }
            }
        }
        let mut sample = Self::new(tick, t_ns, level, source, "");
        let mut fill = Fill {
            text: &mut sample.text,
            len: 0,
        };
        // A full buffer ends the formatting: the text is cut, which is what the capacity means.
        let _ = std::fmt::Write::write_fmt(&mut fill, args);
        sample.text_len = fill.len as u16;
        sample
    }

    /// The text, or the valid UTF-8 prefix of it if a peer wrote garbage.
    pub fn text(&self) -> &str {
        let bytes = &self.text[..usize::from(self.text_len).min(LOG_TEXT_CAPACITY)];
        match std::str::from_utf8(bytes) {
            Ok(text) => text,
            // The prefix before the first invalid byte is valid UTF-8.
            Err(e) => std::str::from_utf8(&bytes[..e.valid_up_to()]).unwrap_or_default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{CdrDecodeError, Sample, CDR_HEADER};

    #[test]
    fn formatted_log_equals_the_built_one_and_is_cut_at_capacity() {
        use crate::{LogLevel, Role};
        let built = Log::new(3, 4, LogLevel::Warn, Role::Plant, "tick 3: 12.5 N·m");
        let formatted = Log::format(
            3,
            4,
            LogLevel::Warn,
            Role::Plant,
            format_args!("tick {}: {:.1} N·m", 3, 12.5),
        );
        assert_eq!(formatted.text(), built.text());
        let long = "é".repeat(LOG_TEXT_CAPACITY);
        let cut = Log::format(0, 0, LogLevel::Info, Role::Plant, format_args!("{long}"));
        assert_eq!(
            cut.text(),
            Log::new(0, 0, LogLevel::Info, Role::Plant, &long).text()
        );
        assert!(cut.text().len() <= LOG_TEXT_CAPACITY && cut.text().len() + 1 >= LOG_TEXT_CAPACITY);
    }

    #[test]
    fn sizes_are_as_designed() {
        assert_eq!(std::mem::size_of::<Measurement>(), 40);
        assert_eq!(std::mem::size_of::<Truth>(), 88);
        assert_eq!(std::mem::size_of::<Estimate>(), 96);
        assert_eq!(std::mem::size_of::<Command>(), 88);
        assert_eq!(std::mem::size_of::<Timing>(), 72);
        assert_eq!(std::mem::size_of::<Log>(), 264);
    }

    #[test]
    fn cdr_is_header_then_little_endian_fields() {
        let m = Measurement {
            tick: 7,
            t_ns: 7_000_000,
            speed_mps: 80.0,
            wheel_speed_radps: 266.5,
            torque_nm: 1.5,
        };
        let cdr = m.to_cdr();
        assert_eq!(&cdr[..4], &CDR_HEADER);
        assert_eq!(cdr.len(), 44);
        assert_eq!(u64::from_le_bytes(cdr[4..12].try_into().unwrap()), 7);
        assert_eq!(
            u64::from_le_bytes(cdr[12..20].try_into().unwrap()),
            7_000_000
        );
        assert_eq!(f64::from_le_bytes(cdr[20..28].try_into().unwrap()), 80.0);
        assert_eq!(f64::from_le_bytes(cdr[36..44].try_into().unwrap()), 1.5);
        assert_eq!(Measurement::from_cdr(&cdr), Ok(m));
    }

    #[test]
    fn from_cdr_rejects_bad_messages() {
        let cdr = Timing::default().to_cdr();
        assert!(matches!(
            Timing::from_cdr(&cdr[..20]),
            Err(CdrDecodeError::Length {
                expected: 72,
                found: 16
            })
        ));
        let mut big_endian = cdr.clone();
        big_endian[1] = 0x00;
        assert!(matches!(
            Timing::from_cdr(&big_endian),
            Err(CdrDecodeError::Header { .. })
        ));
        assert!(Timing::from_cdr(&[]).is_err());
    }

    #[test]
    fn ros2msg_lists_every_field_in_order() {
        assert_eq!(
            Measurement::ROS2MSG,
            "uint64 tick\nuint64 t_ns\nfloat64 speed_mps\nfloat64 wheel_speed_radps\nfloat64 torque_nm\n"
        );
        assert!(Log::ROS2MSG.ends_with("uint8[244] text\n"));
        assert_eq!(Truth::ROS2MSG.lines().count(), 12);
    }

    #[test]
    fn log_text_is_cut_at_a_char_boundary() {
        let long = "é".repeat(200);
        let log = Log::new(1, 2, crate::LogLevel::Warn, crate::Role::Plant, &long);
        assert_eq!(log.text().len(), LOG_TEXT_CAPACITY);
        assert!(log.text().chars().all(|c| c == 'é'));
        assert_eq!(
            Log::new(0, 0, crate::LogLevel::Info, crate::Role::Launcher, "hi").text(),
            "hi"
        );
    }
}
