//! Kalman filter on the optimal slip (paper eq. 17–20), measurement variance from MC dropout.

/// The optimal slip's motion model.
#[derive(serde::Serialize, Debug, Clone, Copy, PartialEq, Eq)]
pub enum KalmanModel {
    /// λ*(k) = λ*(k−1) + η (eq. 17): piecewise constant.
    RandomWalk,
    /// λ*(k) = λ*(k−1) + ρ(k−1) + η₁, ρ(k) = ρ(k−1) + η₂ (eq. 18): piecewise constant rate.
    ConstantRate,
}

/// Settings of the Kalman filter (the paper's values by default).
#[derive(serde::Serialize, Debug, Clone, Copy, PartialEq)]
pub struct KalmanConfig {
    pub model: KalmanModel,
    /// State noise variance Q (paper (1e-5)³; the authors' code (5e-6)³).
    pub state_noise: f64,
    /// R_k = (σ²_k)^power (paper: 3).
    pub variance_power: i32,
    /// Initial state x̂(0).
    pub initial_slip: f64,
    /// Initial error variance P(0).
    pub initial_variance: f64,
}

impl Default for KalmanConfig {
    fn default() -> Self {
        Self {
            model: KalmanModel::RandomWalk,
            state_noise: 1e-15,
            variance_power: 3,
            initial_slip: 0.15,
            initial_variance: 0.0,
        }
    }
}

/// The filter; state [λ*, rate], the rate unused by the random walk.
#[derive(Debug, Clone)]
pub struct SlipKalman {
    config: KalmanConfig,
    x: [f64; 2],
    p: [[f64; 2]; 2],
}

impl SlipKalman {
    pub fn new(config: KalmanConfig) -> Self {
        let p0 = config.initial_variance;
        Self {
            config,
            x: [config.initial_slip, 0.0],
            p: [[p0, 0.0], [0.0, p0]],
        }
    }

    /// One predict + update with measurement `z` of variance `variance` (eq. 20); returns x̂₁.
    pub fn update(&mut self, z: f64, variance: f64) -> f64 {
        let q = self.config.state_noise;
        // R = 0 (all passes agree) would make the gain exactly 1; the tiny floor keeps 0/0 out.
        let r = variance
            .max(0.0)
            .powi(self.config.variance_power)
            .max(1e-300);
        if !z.is_finite() || !r.is_finite() {
            return self.x[0];
        }
        match self.config.model {
            KalmanModel::RandomWalk => {
                let prior = self.p[0][0] + q;
                let gain = prior / (prior + r);
                self.x[0] += gain * (z - self.x[0]);
                self.p[0][0] = (1.0 - gain) * prior;
            }
            KalmanModel::ConstantRate => {
                // Predict with A = [[1, 1], [0, 1]], Q = q I.
                let [x1, x2] = self.x;
                let [[p11, p12], [p21, p22]] = self.p;
                let (x1, x2) = (x1 + x2, x2);
                let m11 = p11 + p12 + p21 + p22 + q;
                let m12 = p12 + p22;
                let m21 = p21 + p22;
                let m22 = p22 + q;
                // Update with C = [1, 0].
                let s = m11 + r;
                let (k1, k2) = (m11 / s, m21 / s);
                let innovation = z - x1;
                self.x = [x1 + k1 * innovation, x2 + k2 * innovation];
                self.p = [
                    [(1.0 - k1) * m11, (1.0 - k1) * m12],
                    [m21 - k2 * m11, m22 - k2 * m12],
                ];
            }
        }
        self.x[0]
    }

    pub fn state(&self) -> f64 {
        self.x[0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trusts_confident_measurements_more() {
        let mut sure = SlipKalman::new(KalmanConfig::default());
        let mut unsure = sure.clone();
        for _ in 0..50 {
            sure.update(0.06, 1e-5);
            unsure.update(0.06, 1e-2);
        }
        assert!((sure.state() - 0.06).abs() < 1e-3, "{}", sure.state());
        assert!((unsure.state() - 0.15).abs() < 1e-3, "{}", unsure.state());
    }

    #[test]
    fn constant_rate_follows_a_ramp_without_lag() {
        let config = KalmanConfig {
            model: KalmanModel::ConstantRate,
            state_noise: 1e-8,
            initial_variance: 1.0,
            ..KalmanConfig::default()
        };
        let mut kf = SlipKalman::new(config);
        let mut walk = SlipKalman::new(KalmanConfig {
            state_noise: 1e-8,
            initial_variance: 1.0,
            ..KalmanConfig::default()
        });
        let (mut rate_err, mut walk_err) = (0.0, 0.0);
        for k in 0..400 {
            let z = 0.1 + 1e-4 * k as f64;
            rate_err = (kf.update(z, 1e-2) - z).abs();
            walk_err = (walk.update(z, 1e-2) - z).abs();
        }
        assert!(rate_err < walk_err / 5.0, "{rate_err} vs {walk_err}");
    }
}
