//! On-policy training data for `mlp-cl`: the windows that closed-loop runs actually feed a
//! network, labelled with the plant's true λ*.
//!
//! The paper's windows are 50 consecutive points of one curve swept from low to high slip. In
//! closed loop nothing sweeps the slip: it sits at the set point, so the windows are clusters
//! of one region of the curve, hold the touchdown transient, mix two surfaces at a change, and
//! lie past the peak when the estimate overshoots. A network trained on the diagonal has never
//! seen any of that. Here the windows come from closed-loop runs on a sweep's random runways,
//! driven by several estimators (so that they cover the slips the loop can reach, on both sides
//! of the peak), and then by the network itself, round after round (DAgger): each round adds
//! the windows the last network caused, so the next one learns to recover from its own errors.

use crate::dataset::Windows;
use rayon::prelude::*;
use slipstream_estimator::learned::{DelayLine, LearnedConfig, ModelSource};
use slipstream_estimator::EstimatorConfig;
use slipstream_schemas::VariantCode;
use slipstream_sim::RunConfig;
use slipstream_sweep::Spec;

/// Which estimators drive the runs of one collection round.
#[derive(Debug, Clone, PartialEq)]
pub enum Drivers {
    /// The first round: `rls-cd`, `gt`, and `fixed` at a slip drawn per run from
    /// `fixed_slips`, so that the windows cover the whole reachable range of the curve.
    Seed { fixed_slips: [f64; 2] },
    /// A later round: the network being trained drives: `variant` (`mlp-cl` or `mlp-r`) with
    /// its default settings, its weights from the folder `dir`.
    Network {
        variant: VariantCode,
        dir: std::path::PathBuf,
    },
}

impl Drivers {
    /// The first round's drivers (and the validation runs'): `fixed` spread over a slip of
    /// 0.03 to 0.35.
    pub const SEED: Drivers = Drivers::Seed {
        fixed_slips: [0.03, 0.35],
    };
}

/// How the windows of a round are taken.
#[derive(Debug, Clone, PartialEq)]
pub struct Collect {
    /// Keep one window in this many delay-line samples (one sample every 5 ms).
    pub keep_every: u64,
    /// Settings of the delay line (taps, period): those of the network's estimator.
    pub learned: LearnedConfig,
}

impl Default for Collect {
    fn default() -> Self {
        Self {
            keep_every: 8,
            learned: LearnedConfig::default(),
        }
    }
}

/// A round of collection could not run.
#[derive(Debug, thiserror::Error)]
pub enum CollectError {
    #[error("run {run} of sweep `{sweep}`: {reason}")]
    Run {
        sweep: String,
        run: u64,
        reason: String,
    },
}

/// The estimators that drive run `run`.
fn drivers_of(drivers: &Drivers, run: u64) -> Vec<EstimatorConfig> {
    match drivers {
        Drivers::Seed {
            fixed_slips: [lo, hi],
        } => {
            // A reproducible slip per run, spread over [lo, hi] (golden-ratio sequence).
            let u = (run as f64 * 0.618_033_988_749_895).fract();
            let mut fixed = EstimatorConfig::for_variant(VariantCode::Fixed);
            fixed.fixed_slip = lo + (hi - lo) * u;
            vec![
                EstimatorConfig::for_variant(VariantCode::RlsCd),
                EstimatorConfig::for_variant(VariantCode::Gt),
                fixed,
            ]
        }
        Drivers::Network { variant, dir } => {
            let mut config = EstimatorConfig::for_variant(*variant);
            config.learned.models = ModelSource::Dir(dir.clone());
            vec![config]
        }
    }
}

/// The windows of one closed-loop run, as the estimator's delay line holds them each time it
/// takes a sample, every `keep_every`-th kept, with the true λ* of that tick.
fn windows_of_run(config: &RunConfig, collect: &Collect) -> Result<Windows, String> {
    let mut line = DelayLine::new(collect.learned.taps, collect.learned.sample_every_ticks);
    let mut out = Windows::default();
    let mut samples = 0u64;
    slipstream_sim::run_with(config, |record| {
        let e = &record.estimate;
        let usable = e.slip.is_finite() && e.friction.is_finite();
        if usable && line.offer(e.tick, e.slip as f32, e.friction as f32) {
            samples += 1;
            if samples.is_multiple_of(collect.keep_every) && record.truth.optimal_slip.is_finite() {
                out.inputs.extend_from_slice(line.window());
                out.targets.push(record.truth.optimal_slip as f32);
                out.curve.push(0);
            }
        }
    })
    .map_err(|e| e.to_string())?;
    Ok(out)
}

/// Runs `runs` of `spec` in closed loop with each driver and returns their windows, in run
/// order (the same for any number of threads). `progress` is called after each run.
pub fn collect(
    spec: &Spec,
    runs: std::ops::Range<u64>,
    drivers: &Drivers,
    collect: &Collect,
    progress: &(dyn Fn() + Sync),
) -> Result<Windows, CollectError> {
    let per_run: Vec<Result<Windows, CollectError>> = runs
        .into_par_iter()
        .map(|run| {
            let fail = |reason: String| CollectError::Run {
                sweep: spec.name.clone(),
                run,
                reason,
            };
            let drawn = spec.draw(run);
            let scenario =
                slipstream_scenarios::parse(&format!("{}#{run}", spec.name), &drawn.text)
                    .map_err(|e| fail(e.to_string()))?;
            let mut windows = Windows::default();
            for estimator in drivers_of(drivers, run) {
                let mut config = RunConfig::new(scenario.clone(), estimator);
                config.loop_mode = Some(slipstream_schemas::LoopMode::Closed);
                windows.append(windows_of_run(&config, collect).map_err(fail)?);
            }
            progress();
            Ok(windows)
        })
        .collect();
    let mut all = Windows::default();
    for windows in per_run {
        all.append(windows?);
    }
    Ok(all)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> Spec {
        Spec::parse(
            "test.toml",
            r#"
name = "t"
estimators = ["gt"]
runs = 4
seed = 5
[draw]
segments = [1, 2]
boundaries = ["time"]
segment_s = [1.0, 2.0]
segment_m = [50.0, 100.0]
initial_speed_mps = [30.0, 35.0]
noise_scale = [1.0, 1.0]
vehicles = ["reference"]
weights = { named = 1.0, burckhardt = 1.0, pacejka = 0.0 }
burckhardt = { c1 = [0.19, 1.38], c2 = [6.0, 95.0], c3 = [0.06, 0.67] }
pacejka = { b = [4.0, 14.0], c = [1.2, 2.0], d = [0.15, 1.2], e = [0.5, 1.0] }
"#,
        )
        .unwrap()
    }

    #[test]
    fn windows_are_what_the_delay_line_held_labelled_with_the_true_optimum() {
        let spec = spec();
        let drivers = Drivers::Seed {
            fixed_slips: [0.05, 0.3],
        };
        let windows = collect(&spec, 0..2, &drivers, &Collect::default(), &|| {}).unwrap();
        assert!(windows.len() > 100, "{} windows", windows.len());
        assert_eq!(windows.inputs.len(), windows.len() * 100);
        for i in 0..windows.len() {
            let t = windows.targets[i];
            assert!((0.01..0.6).contains(&t), "target {t}");
            assert!(windows.input(i).iter().all(|x| x.is_finite()));
        }
        // Newest first: a window's second pair is the first pair of the window kept 8 samples
        // earlier shifted by 7, so consecutive windows of one run overlap.
        let (a, b) = (windows.input(1), windows.input(2));
        assert_eq!(&a[..2 * 42], &b[2 * 8..]);
        // Reproducible, whatever the threads.
        let again = collect(&spec, 0..2, &drivers, &Collect::default(), &|| {}).unwrap();
        assert_eq!(again, windows);
    }
}
