//! Sensor faults: NaN, ±∞, zero or negative readings, a frozen sensor and a jump in ω. The
//! estimator rejects what is invalid and holds, the controller falls back instead of
//! commanding garbage, the run still stops, and `/stack/log` says what happened.

use slipstream_estimator::EstimatorConfig;
use slipstream_schemas::VariantCode;
use slipstream_sim::{run_with, RunConfig, TickRecord};

/// The `dw` scenario (dry, then wet from 3 s) with one fault over [2.0, 2.3) s.
fn scenario_with(fault: &str) -> slipstream_scenarios::Scenario {
    let text = format!(
        "{}\n[[sensor_faults]]\n{fault}\nstart_s = 2.0\nend_s = 2.3\n",
        include_str!("../scenarios/dw.toml")
    );
    slipstream_scenarios::parse("faulty.toml", &text).unwrap()
}

const FAULTS: [&str; 10] = [
    "kind = \"nan\"\nsignal = \"wheel_speed\"",
    "kind = \"nan\"\nsignal = \"speed\"",
    "kind = \"inf\"\nsignal = \"speed\"",
    "kind = \"-inf\"\nsignal = \"wheel_speed\"",
    "kind = \"nan\"\nsignal = \"torque\"",
    "kind = \"zero\"\nsignal = \"speed\"",
    "kind = \"negative\"\nsignal = \"speed\"",
    "kind = \"negative\"\nsignal = \"wheel_speed\"",
    "kind = \"frozen\"",
    "kind = \"offset\"\nsignal = \"wheel_speed\"\noffset = 60.0",
];

#[test]
fn every_estimator_and_the_controller_ride_through_every_sensor_fault() {
    for variant in [VariantCode::Rls, VariantCode::Kal, VariantCode::MlpS] {
        let clean = RunConfig::new(
            slipstream_scenarios::builtin("dw").unwrap(),
            EstimatorConfig::for_variant(variant),
        );
        let clean = slipstream_sim::run(&clean).unwrap();
        for fault in FAULTS {
            let config =
                RunConfig::new(scenario_with(fault), EstimatorConfig::for_variant(variant));
            let max_torque = config.scenario.vehicle.max_brake_torque_nm;
            let mut during: Vec<TickRecord> = Vec::new();
            let summary = run_with(&config, |r| {
                let t = r.measurement.t_ns as f64 * 1e-9;
                // What the controller commands is always a usable torque.
                assert!(
                    r.command.torque_nm.is_finite()
                        && (0.0..=max_torque * 1.0001).contains(&r.command.torque_nm),
                    "{fault}: tick {}: torque {}",
                    r.measurement.tick,
                    r.command.torque_nm
                );
                assert!(
                    r.estimate.optimal_slip.is_finite() || t < 0.5,
                    "{fault}: λ̂* held"
                );
                if fault.contains("offset") && r.measurement.tick == 2000 {
                    assert_eq!(
                        r.command.fallback, 1,
                        "{fault}: the jump itself is rejected"
                    );
                }
                if (2.01..2.3).contains(&t) {
                    during.push(*r);
                }
            })
            .unwrap();
            let what = format!("{}: {fault}", variant.name());
            // The controller falls back while the measurements are bad (a frozen sensor is
            // caught after a few repeated readings).
            // Only readings that are wrong count: minus a wheel speed of ~0 (a locked wheel)
            // is a true reading.
            let (m, t) = (|r: &TickRecord| r.measurement, |r: &TickRecord| r.truth);
            let wrong: Vec<&TickRecord> = during
                .iter()
                .filter(|r| {
                    !(m(r).torque_nm.is_finite()
                        && (m(r).speed_mps - t(r).speed_mps).abs() < 0.5
                        && (m(r).wheel_speed_radps - t(r).wheel_speed_radps).abs() < 1.0)
                })
                .collect();
            assert!(!wrong.is_empty(), "{what}: no wrong reading in the window");
            if fault.contains("offset") {
                // A jump in ω is caught where it happens; an offset that stays within what the
                // brake and the runway could do over the ticks since the jump is taken as the
                // new level once physics allows it (no estimator can tell it from a real
                // change): the first ticks of the offset, at least, fall back.
                let rejected = wrong.iter().take_while(|r| r.command.fallback == 1).count();
                assert!(
                    rejected >= 5,
                    "{what}: only {rejected} ticks of the jump rejected"
                );
            } else {
                let fallback = wrong.iter().filter(|r| r.command.fallback == 1).count();
                assert!(
                    fallback as f64 >= 0.95 * wrong.len() as f64,
                    "{what}: fallback on {fallback} of {} ticks with wrong readings",
                    wrong.len()
                );
            }
            // The estimate holds: while the measurements are rejected (the controller on its
            // fallback), the variant's λ̂* (before the output filter) does not move.
            let mut held_ticks = 0;
            for pair in during.windows(2) {
                if pair[0].command.fallback == 1 && pair[1].command.fallback == 1 {
                    held_ticks += 1;
                    assert_eq!(
                        pair[1].estimate.raw_optimal_slip.to_bits(),
                        pair[0].estimate.raw_optimal_slip.to_bits(),
                        "{what}: λ̂* moved at tick {} during the fault",
                        pair[1].measurement.tick
                    );
                }
            }
            assert!(held_ticks >= 10, "{what}: only {held_ticks} held ticks");
            // And the run recovers: it stops, not far beyond the clean run.
            assert!(summary.stopped, "{what}");
            assert!(
                summary.stop_distance_m < 1.05 * clean.stop_distance_m,
                "{what}: {} m against {} m",
                summary.stop_distance_m,
                clean.stop_distance_m
            );
            let after = summary.fallback_ticks;
            assert!(after < 2000, "{what}: {after} fallback ticks in all");
        }
    }
}

#[test]
fn a_bad_fault_table_is_refused_with_its_field() {
    for (fault, expected) in [
        (
            "kind = \"melt\"\nsignal = \"speed\"",
            "unknown fault `melt`",
        ),
        ("kind = \"nan\"", "needs `signal"),
        (
            "kind = \"nan\"\nsignal = \"altitude\"",
            "unknown signal `altitude`",
        ),
        ("kind = \"offset\"\nsignal = \"speed\"", "needs `offset"),
    ] {
        let text = format!(
            "{}\n[[sensor_faults]]\n{fault}\nstart_s = 1.0\nend_s = 2.0\n",
            include_str!("../scenarios/d.toml")
        );
        let err = slipstream_scenarios::parse("f.toml", &text)
            .unwrap_err()
            .to_string();
        assert!(err.contains("f.toml:") && err.contains(expected), "{err}");
    }
    let text = format!(
        "{}\n[[sensor_faults]]\nkind = \"zero\"\nsignal = \"speed\"\nstart_s = 3.0\nend_s = 1.0\n",
        include_str!("../scenarios/d.toml")
    );
    let err = slipstream_scenarios::parse("f.toml", &text)
        .unwrap_err()
        .to_string();
    assert!(err.contains("end must be after the start"), "{err}");
}

#[test]
fn the_stack_log_says_what_the_estimator_rejected() {
    let dir = std::env::temp_dir().join(format!("slipstream-faults-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scenario = dir.join("faulty.toml");
    std::fs::write(
        &scenario,
        format!(
            "{}\n[[sensor_faults]]\nkind = \"nan\"\nsignal = \"wheel_speed\"\nstart_s = 1.0\nend_s = 1.2\n\
             \n[[sensor_faults]]\nkind = \"frozen\"\nstart_s = 3.0\nend_s = 3.1\n",
            include_str!("../scenarios/d.toml")
        ),
    )
    .unwrap();
    let recording = dir.join("faulty.mcap");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_slipstream"))
        .args(["run", "--estimator", "rls", "--scenario"])
        .arg(&scenario)
        .arg("--out")
        .arg(&recording)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let bytes = std::fs::read(&recording).unwrap();
    let mut texts = Vec::new();
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        if message.channel.topic == "/stack/log" {
            texts.push(String::from_utf8_lossy(&message.data).into_owned());
        }
    }
    let all = texts.join("\n");
    for expected in [
        "measurement rejected: wheel speed is not a finite number",
        "measurements valid again after 200 rejected",
        "measurement rejected: speed and wheel speed frozen",
        "falling back to the conservative set point",
    ] {
        assert!(
            all.contains(expected),
            "/stack/log lacks `{expected}`:\n{all}"
        );
    }
}
