//! The live bridge's pacing and its ear on the SDK, apart from its process so that they can be
//! tested on their own.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// Lets at most `rate` samples a second through, a token bucket: tokens accrue at `rate` a
/// second up to a fiftieth of a second's worth (at least one), and each sample that passes
/// takes one. The bridge drains every few milliseconds, so samples come in bursts: a rate
/// above the drain rate passes several of a burst, and after a pause at most the bucket's
/// worth goes out at once.
#[derive(Debug, Clone)]
pub struct Pace {
    rate: f64,
    capacity: f64,
    tokens: f64,
    last: Option<Instant>,
}

impl Pace {
    /// At most `rate` a second (`rate` > 0).
    pub fn per_second(rate: f64) -> Self {
        let capacity = (rate / 50.0).max(1.0);
        Self {
            rate,
            capacity,
            tokens: capacity,
            last: None,
        }
    }

    /// Every sample.
    pub fn unlimited() -> Self {
        Self::per_second(f64::INFINITY)
    }

    /// Whether a sample at `now` goes through.
    pub fn admit(&mut self, now: Instant) -> bool {
        if self.rate.is_infinite() {
            return true;
        }
        if let Some(last) = self.last {
            let accrued = now.saturating_duration_since(last).as_secs_f64() * self.rate;
            self.tokens = (self.tokens + accrued).min(self.capacity);
        }
        self.last = Some(now);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// Listens to what Foxglove's SDK logs for one notice: a client's outbox was full and its
/// oldest messages were dropped. The SDK says so at most once every 30 s and counts nothing,
/// so this counts the notices, not the messages.
pub struct OutboxNotices(pub Arc<AtomicU64>);

impl tracing::Subscriber for OutboxNotices {
    fn enabled(&self, metadata: &tracing::Metadata<'_>) -> bool {
        metadata.is_event() && metadata.target().starts_with("foxglove")
    }

    fn new_span(&self, _: &tracing::span::Attributes<'_>) -> tracing::span::Id {
        tracing::span::Id::from_u64(1)
    }

    fn record(&self, _: &tracing::span::Id, _: &tracing::span::Record<'_>) {}

    fn record_follows_from(&self, _: &tracing::span::Id, _: &tracing::span::Id) {}

    fn event(&self, event: &tracing::Event<'_>) {
        struct Message(bool);
        impl tracing::field::Visit for Message {
            fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
                if field.name() == "message" {
                    let text = format!("{value:?}");
                    self.0 |= text.starts_with("outbox for client") && text.ends_with("full");
                }
            }
        }
        let mut message = Message(false);
        event.record(&mut message);
        if message.0 {
            self.0.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn enter(&self, _: &tracing::span::Id) {}

    fn exit(&self, _: &tracing::span::Id) {}
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    /// Samples of a 1 kHz stream for one second that pass, drained every 2 ms.
    fn passed(rate: f64) -> usize {
        let mut pace = Pace::per_second(rate);
        let t0 = Instant::now();
        (0..1000u64)
            .filter(|k| pace.admit(t0 + Duration::from_millis(k - k % 2)))
            .count()
    }

    #[test]
    fn a_steady_stream_is_thinned_to_the_rate_even_when_drained_in_bursts() {
        let at_100 = passed(100.0);
        assert!((99..=102).contains(&at_100), "{at_100}");
        // Above the drain rate too: several of a burst pass.
        let at_1000 = passed(1000.0);
        assert!(at_1000 >= 990, "{at_1000}");
        let at_400 = passed(400.0);
        assert!((398..=410).contains(&at_400), "{at_400}");
    }

    #[test]
    fn unlimited_lets_everything_through_and_a_pause_opens_no_long_burst() {
        let mut all = Pace::unlimited();
        let t0 = Instant::now();
        assert!((0..50).all(|_| all.admit(t0)));
        let mut pace = Pace::per_second(10.0);
        assert!(pace.admit(t0));
        assert!(!pace.admit(t0 + Duration::from_millis(1)));
        let later = t0 + Duration::from_secs(5);
        // Five seconds idle buy one sample, not fifty.
        assert!(pace.admit(later));
        assert!(!pace.admit(later));
        assert!(pace.admit(later + Duration::from_millis(100)));
    }

    #[test]
    fn the_sdks_outbox_full_notice_is_counted_and_nothing_else() {
        let count = Arc::new(AtomicU64::new(0));
        tracing::subscriber::with_default(OutboxNotices(count.clone()), || {
            let client = "127.0.0.1:50000";
            tracing::info!(target: "foxglove::websocket::connected_client", "outbox for client {client} full");
            tracing::info!(target: "foxglove::websocket::server", "client {client} connected");
            tracing::info!(target: "elsewhere", "outbox for client {client} full");
        });
        assert_eq!(count.load(Ordering::Relaxed), 1);
    }
}
