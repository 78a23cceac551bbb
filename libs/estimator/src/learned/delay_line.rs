/// The learned variants' input: the newest `taps` (λ̂, μ̂) pairs, one taken every
/// `every_ticks`, newest first and interleaved `[λ1, μ1, λ2, μ2, …]`. It starts filled with
/// (0, 0), the pair of a free-rolling wheel at touchdown.
#[derive(Debug, Clone)]
pub struct DelayLine {
    every_ticks: u64,
    window: Vec<f32>,
}

impl DelayLine {
    pub fn new(taps: usize, every_ticks: u64) -> Self {
        Self {
            every_ticks: every_ticks.max(1),
            window: vec![0.0; 2 * taps],
        }
    }

    /// Offers tick `tick`'s pair; it is taken on ticks that are multiples of the period.
    /// Returns whether it was taken.
    #[inline]
    pub fn offer(&mut self, tick: u64, slip: f32, friction: f32) -> bool {
        if !tick.is_multiple_of(self.every_ticks) {
            return false;
        }
        let n = self.window.len();
        self.window.copy_within(0..n - 2, 2);
        self.window[0] = slip;
        self.window[1] = friction;
        true
    }

    /// Newest first, interleaved.
    pub fn window(&self) -> &[f32] {
        &self.window
    }

    pub fn reset(&mut self) {
        self.window.fill(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn takes_every_fifth_tick_newest_first() {
        let mut line = DelayLine::new(3, 5);
        let mut taken = 0;
        for tick in 0..16u64 {
            taken += usize::from(line.offer(tick, tick as f32, -(tick as f32)));
        }
        assert_eq!(taken, 4); // ticks 0, 5, 10, 15
        assert_eq!(line.window(), &[15.0, -15.0, 10.0, -10.0, 5.0, -5.0]);
    }
}
