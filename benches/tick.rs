//! In-process tick cost: plant + inverse model + estimator + controller (`cargo bench`).
//!
//! Prints, per variant, the cost of a whole tick (mean over a full run, and per-tick median and
//! p99), the estimator step alone, and the wall time of a whole scenario.

use slipstream_controller::SlipController;
use slipstream_estimator::variants::{
    EstimatorInput, OptimalSlipEstimator, PeakFinder, Rls, RlsConfig,
};
use slipstream_estimator::EstimatorConfig;
use slipstream_plant::{Plant, PlantStatus};
use slipstream_scenarios::builtin;
use slipstream_schemas::VariantCode;
use slipstream_sim::RunConfig;
use std::hint::black_box;
use std::time::Instant;

/// The project's quantile (`slipstream_stats`), in whole ns.
fn percentile(sorted: &[u64], p: f64) -> u64 {
    slipstream_stats::quantile_u64(sorted, p).round() as u64
}

/// One full run with every tick timed; returns (per-tick ns sorted, total ns, ticks).
fn timed_run(config: &RunConfig) -> (Vec<u64>, u64) {
    let mut plant = Plant::new(config.scenario.plant_config(config.seed())).unwrap();
    let mut estimator = config.estimator.build(config.scenario.vehicle).unwrap();
    let mut controller = SlipController::new(config.controller_config()).unwrap();
    let mut ticks = Vec::with_capacity(40_000);
    let start = Instant::now();
    loop {
        let t0 = Instant::now();
        let tick = plant.observe();
        let estimate = estimator.step(&tick.measurement, tick.truth.optimal_slip);
        let output = controller.step(&tick.measurement, Some(&estimate));
        let status = plant.advance(black_box(output.command.torque_nm));
        ticks.push(t0.elapsed().as_nanos() as u64);
        if status != PlantStatus::Running {
            break;
        }
    }
    let total = start.elapsed().as_nanos() as u64;
    ticks.sort_unstable();
    (ticks, total)
}

fn whole_ticks() {
    println!("whole tick (plant + inverse model + estimator + controller), scenario dws and s:");
    println!(
        "{:<8} {:<5} {:>8} {:>10} {:>10} {:>10} {:>12}",
        "variant", "scen", "ticks", "mean ns", "p50 ns", "p99 ns", "run ms"
    );
    for &variant in VariantCode::ALL {
        for scenario in ["dws", "s"] {
            let config = RunConfig::new(
                builtin(scenario).unwrap(),
                EstimatorConfig::for_variant(variant),
            );
            // Untimed-per-tick runs for the mean and the whole-run time; best of 5.
            let mut best_total = u64::MAX;
            let mut ticks = 0;
            for _ in 0..5 {
                let start = Instant::now();
                let summary = slipstream_sim::run(black_box(&config)).unwrap();
                best_total = best_total.min(start.elapsed().as_nanos() as u64);
                ticks = summary.ticks;
            }
            let (per_tick, _) = timed_run(&config);
            println!(
                "{:<8} {:<5} {:>8} {:>10.0} {:>10} {:>10} {:>12.2}",
                variant.name(),
                scenario,
                ticks,
                best_total as f64 / ticks as f64,
                percentile(&per_tick, 0.5),
                percentile(&per_tick, 0.99),
                best_total as f64 * 1e-6,
            );
        }
    }
}

fn rls_step() {
    // Pairs from a closed-loop run on dws, replayed through a fresh RLS.
    let config = RunConfig::new(
        builtin("dws").unwrap(),
        EstimatorConfig::for_variant(VariantCode::Rls),
    );
    let mut inputs = Vec::new();
    slipstream_sim::run_with(&config, |r| {
        inputs.push(EstimatorInput {
            tick: r.estimate.tick,
            t_ns: r.estimate.t_ns,
            slip: r.estimate.slip,
            friction: r.estimate.friction,
            valid: r.estimate.valid != 0,
            true_optimal_slip: f64::NAN,
        })
    })
    .unwrap();
    let mut samples = Vec::new();
    for _ in 0..10 {
        let mut rls = Rls::new(RlsConfig::default());
        let start = Instant::now();
        for input in &inputs {
            black_box(rls.estimate(black_box(input)));
        }
        samples.push(start.elapsed().as_nanos() as u64 / inputs.len() as u64);
    }
    samples.sort_unstable();
    println!(
        "\nrls step (update + peak search), {} pairs of dws: median of 10 passes {} ns",
        inputs.len(),
        percentile(&samples, 0.5)
    );

    let theta = nalgebra::SVector::<f64, 5>::from(Rls::new(RlsConfig::default()).parameters());
    let finder = PeakFinder::new();
    let n = 100_000;
    let start = Instant::now();
    for _ in 0..n {
        black_box(finder.peak(black_box(&theta)));
    }
    let fast = start.elapsed().as_nanos() as f64 / n as f64;
    let start = Instant::now();
    for _ in 0..1000 {
        let h = |x: f64| {
            theta[0]
                + theta[1] * x
                + theta[2] * (-4.99 * x).exp()
                + theta[3] * (-18.43 * x).exp()
                + theta[4] * (-65.62 * x).exp()
        };
        let best = (0..=5000)
            .map(|i| i as f64 / 5000.0)
            .max_by(|a, b| h(*a).total_cmp(&h(*b)));
        black_box(best);
    }
    let scan = start.elapsed().as_nanos() as f64 / 1000.0;
    println!("peak search: coarse grid + refinement {fast:.0} ns, 5000-point scan {scan:.0} ns");
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --benches` does not and only checks it builds.
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    whole_ticks();
    rls_step();
}
