//! Replay throughput per core (`cargo bench --bench replay`).
//!
//! Records the `sws` scenario (closed loop with `kal`, 23 s simulated) in-process to an MCAP
//! file exactly as the recorder writes it, then on one thread: reading and decoding the file,
//! and replaying each variant alone, and `mlp-d` + `kal` together (which share their passes).

use slipstream_estimator::EstimatorConfig;
use slipstream_run::{Manifest, Mode, RunSpec};
use slipstream_schemas::VariantCode;
use std::time::Instant;

fn main() {
    let spec = RunSpec::from_args(&["--scenario".into(), "sws".into()]).unwrap();
    let config = spec.run_config().unwrap();
    let path = std::env::temp_dir().join(format!(
        "slipstream-bench-replay-{}.mcap",
        std::process::id()
    ));
    let mut recorder = slipstream_recorder::Recorder::create(
        &path,
        &Manifest::new(&spec, &config, Mode::Lockstep, &Default::default(), 0).to_metadata(),
        0,
    )
    .unwrap();
    slipstream_sim::run_with(&config, |r| {
        let t = r.measurement.t_ns;
        recorder.record(&r.truth, t, 0).unwrap();
        recorder.record(&r.measurement, t, 0).unwrap();
        recorder.record(&r.estimate, t, 0).unwrap();
        recorder.record(&r.command, t, 0).unwrap();
    })
    .unwrap();
    recorder.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();

    let best_of = |runs: usize, mut f: Box<dyn FnMut() -> u64 + '_>| -> (u64, f64) {
        let mut best = f64::INFINITY;
        let mut ticks = 0;
        for _ in 0..runs {
            let t0 = Instant::now();
            ticks = f();
            best = best.min(t0.elapsed().as_secs_f64());
        }
        (ticks, best)
    };
    let (ticks, s) = best_of(
        5,
        Box::new(|| {
            slipstream_replay::parse(&path, bytes.clone())
                .unwrap()
                .measurements
                .len() as u64
        }),
    );
    println!(
        "read + decode {} MB, {ticks} ticks: {:.1} ms ({:.0} ticks/s)",
        bytes.len() / 1_000_000,
        s * 1e3,
        ticks as f64 / s
    );
    let recording = slipstream_replay::parse(&path, bytes.clone()).unwrap();
    use VariantCode::*;
    let groups: Vec<Vec<VariantCode>> = vec![
        vec![Gt],
        vec![Fixed],
        vec![Rls],
        vec![MlpS],
        vec![MlpD],
        vec![Kal],
        vec![MlpD, Kal],
        EstimatorConfig::available().to_vec(),
    ];
    println!(
        "{:<34} {:>10} {:>14} {:>16}",
        "variants (one thread)", "ms", "ticks/s", "variant-ticks/s"
    );
    for group in groups {
        let (ticks, s) = best_of(
            3,
            Box::new(|| {
                let series = slipstream_replay::replay(&recording, &group, &|_| {}).unwrap();
                series[0].estimates.len() as u64
            }),
        );
        let names: Vec<_> = group.iter().map(|v| v.name()).collect();
        println!(
            "{:<34} {:>10.1} {:>14.0} {:>16.0}",
            names.join(" + "),
            s * 1e3,
            ticks as f64 / s,
            (ticks * group.len() as u64) as f64 / s
        );
    }
    std::fs::remove_file(&path).ok();
}
