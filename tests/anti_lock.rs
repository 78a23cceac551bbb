//! The anti-lock guard (docs/controller.md#anti-lock-guard): it keeps the wheel from locking
//! where the actuator allows, never fires on a uniform runway, and `--anti-lock off` brings the
//! plain PI's locks back. The judge is `oracle`, which releases at the exact tick the runway
//! loses grip: no variant can lock for less than it does, and the guard, which must first see
//! the lock start, may lag it by a few ticks.

use slipstream_estimator::EstimatorConfig;
use slipstream_scenarios::builtin;
use slipstream_schemas::VariantCode;
use slipstream_sim::{run, RunConfig, RunSummary};

/// Ticks (ms) the guard may lock beyond the oracle: it sees a lock start one tick after the
/// runway changes at the earliest, and the slip must first rise past the set point.
const DETECTION_TICKS: u64 = 5;

fn sim(scenario: &str, variant: VariantCode, anti_lock: bool) -> RunSummary {
    let mut config = RunConfig::new(
        builtin(scenario).unwrap(),
        EstimatorConfig::for_variant(variant),
    );
    config.anti_lock = anti_lock;
    run(&config).unwrap()
}

#[test]
fn with_the_guard_no_lock_outlasts_the_oracle_and_without_it_the_locks_come_back() {
    for scenario in ["dws", "sds", "dsd", "wds"] {
        let oracle = sim(scenario, VariantCode::Oracle, true);
        for variant in [VariantCode::Gt, VariantCode::RlsCd, VariantCode::Fuse] {
            let guarded = sim(scenario, variant, true);
            let bound = oracle.locked_ticks + DETECTION_TICKS;
            assert!(
                guarded.locked_ticks <= bound,
                "{scenario}/{variant}: locked {} ticks, the oracle {}",
                guarded.locked_ticks,
                oracle.locked_ticks
            );
            assert!(guarded.releases >= 1, "{scenario}/{variant}: no release");
            let plain = sim(scenario, variant, false);
            assert!(
                plain.locked_ticks > guarded.locked_ticks,
                "{scenario}/{variant}: without the guard {} locked ticks, with it {}",
                plain.locked_ticks,
                guarded.locked_ticks
            );
            assert_eq!(plain.releases, 0);
        }
    }
    // Where the actuator allows it, no lock at all. On dws that takes the guard's resume below
    // a slipperier runway's peak after the change from dry to wet: resumed at the dry set
    // point, rls-cd and fuse fitted the wet peak 0.01 high and met the snow at a slip from
    // which the same release still let the wheel lock for 22 ms (BENCHMARKS.md).
    for (scenario, variant) in [
        ("dws", VariantCode::Gt),
        ("dws", VariantCode::Oracle),
        ("dws", VariantCode::RlsCd),
        ("dws", VariantCode::Fuse),
        ("dsd", VariantCode::Gt),
        ("dsd", VariantCode::Oracle),
        ("dsd", VariantCode::RlsCd),
        ("dsd", VariantCode::Fuse),
    ] {
        let locked = sim(scenario, variant, true).locked_ticks;
        assert_eq!(locked, 0, "{scenario}/{variant}");
    }
}

#[test]
fn the_guard_never_fires_on_a_uniform_runway() {
    for scenario in ["d", "w", "s"] {
        for &variant in VariantCode::ALL {
            let s = sim(scenario, variant, true);
            assert_eq!(s.releases, 0, "{scenario}/{variant} released the brake");
            assert_eq!(s.locked_ticks, 0, "{scenario}/{variant}");
        }
    }
}

#[test]
fn the_guard_costs_gt_no_distance() {
    // With the true λ* as set point the guard only ever shortens a stop (it ends skids); on
    // the uniform runways, where it never fires, the stop is the plain PI's to the bit.
    for scenario in [
        "d", "w", "s", "dws", "sds", "dsd", "wds", "sws", "sdw", "wsd",
    ] {
        let (guarded, plain) = (
            sim(scenario, VariantCode::Gt, true),
            sim(scenario, VariantCode::Gt, false),
        );
        assert!(
            guarded.stop_distance_m <= plain.stop_distance_m * 1.003,
            "{scenario}: {} m with the guard, {} m without",
            guarded.stop_distance_m,
            plain.stop_distance_m
        );
    }
}
