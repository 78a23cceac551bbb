//! The run manifest written into every recording: enough to run it again.

use crate::spec::{Mode, RunSpec};
use slipstream_estimator::learned::{ModelSource, NetworkKind, SHIPPED_MLP_D, SHIPPED_MLP_S};
use slipstream_sim::RunConfig;
use std::collections::BTreeMap;

/// FNV-1a 64, to identify a model file's bytes.
pub fn fnv1a64(bytes: &[u8]) -> String {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        hash ^= u64::from(*b);
        hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("fnv1a64:{hash:016x}")
}

/// Key–value manifest of a run.
pub fn manifest(
    spec: &RunSpec,
    config: &RunConfig,
    mode: Mode,
    start_epoch_ns: u64,
) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert(
        "software".into(),
        format!("slipstream {}", env!("CARGO_PKG_VERSION")),
    );
    m.insert("scenario".into(), config.scenario.name.clone());
    m.insert("scenario_file".into(), config.scenario.file.clone());
    m.insert("scenario_text".into(), config.scenario.text.clone());
    m.insert(
        "estimator".into(),
        config.estimator.variant.name().to_owned(),
    );
    m.insert("estimator_config".into(), format!("{:?}", config.estimator));
    m.insert(
        "controller".into(),
        format!("{:?}", config.controller_config()),
    );
    m.insert("loop".into(), config.loop_mode().name().to_owned());
    m.insert("seed".into(), config.seed().to_string());
    m.insert("mode".into(), mode.name().to_owned());
    m.insert("start_epoch_ns".into(), start_epoch_ns.to_string());
    m.insert(
        "command_line".into(),
        format!(
            "slipstream run --mode {} {}",
            mode.name(),
            spec.to_args().join(" ")
        ),
    );
    m.insert(
        "run_args".into(),
        serde_json::to_string(&spec.to_args()).unwrap_or_default(),
    );
    for kind in [NetworkKind::Standard, NetworkKind::Dropout] {
        let hash = match &config.estimator.learned.models {
            ModelSource::Shipped => fnv1a64(if kind == NetworkKind::Standard {
                SHIPPED_MLP_S
            } else {
                SHIPPED_MLP_D
            }),
            ModelSource::Dir(dir) => std::fs::read(dir.join(kind.file_name()))
                .map_or_else(|e| format!("unreadable: {e}"), |b| fnv1a64(&b)),
        };
        m.insert(format!("model/{}", kind.file_name()), hash);
    }
    m
}
