//! The live bridge's pacing, apart from its process so that it can be tested on its own.

use std::time::{Duration, Instant};

/// Lets at most `rate` samples a second through: one, then none until `1 / rate` has passed.
#[derive(Debug, Clone)]
pub struct Pace {
    interval: Duration,
    next: Option<Instant>,
}

impl Pace {
    /// At most `rate` a second (`rate` > 0).
    pub fn per_second(rate: f64) -> Self {
        Self {
            interval: Duration::from_secs_f64(1.0 / rate),
            next: None,
        }
    }

    /// Every sample.
    pub fn unlimited() -> Self {
        Self {
            interval: Duration::ZERO,
            next: None,
        }
    }

    /// Whether a sample at `now` goes through.
    pub fn admit(&mut self, now: Instant) -> bool {
        if self.next.is_some_and(|next| now < next) {
            return false;
        }
        // From the due time, not from `now`: a steady stream keeps the rate even when the
        // samples come in bursts (the bridge drains every few milliseconds); after a gap longer
        // than a period the schedule restarts rather than letting a burst through.
        let due = self
            .next
            .filter(|n| now - *n < self.interval)
            .unwrap_or(now);
        self.next = Some(due + self.interval);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_steady_stream_is_thinned_to_the_rate() {
        let mut pace = Pace::per_second(100.0);
        let t0 = Instant::now();
        // 1 kHz for one second, drained in bursts of 5 samples every 5 ms.
        let passed = (0..1000u64)
            .filter(|k| pace.admit(t0 + Duration::from_millis(k - k % 5)))
            .count();
        assert!((99..=101).contains(&passed), "{passed}");
    }

    #[test]
    fn unlimited_lets_everything_through_and_a_gap_does_not_open_a_burst() {
        let mut all = Pace::unlimited();
        let t0 = Instant::now();
        assert!((0..50).all(|_| all.admit(t0)));
        let mut pace = Pace::per_second(10.0);
        assert!(pace.admit(t0));
        let later = t0 + Duration::from_secs(5);
        assert!(pace.admit(later));
        assert!(!pace.admit(later + Duration::from_millis(1)));
        assert!(pace.admit(later + Duration::from_millis(100)));
    }
}
