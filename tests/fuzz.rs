//! Property-based fuzzing of every input the tools read: recordings (replay, inspect,
//! recover), scenario files and model files. Each property gets mangled versions of a valid
//! input (cut, bytes flipped, ranges overwritten) and random bytes, and must answer with a
//! result or an error naming the input — never a panic.
//!
//! CI runs 64 cases per property; `PROPTEST_CASES=100000 cargo test --release --test fuzz`
//! runs longer (`scripts/fuzz`). Failures proptest finds are kept in `tests/fuzz.proptest-regressions`
//! and replayed first on every run.

use proptest::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

/// A small real recording: 1500 ticks of `dw` with `rls`, every topic and the manifest.
fn recording() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| {
        use slipstream_run::{Manifest, Mode, RunSpec};
        let spec = RunSpec::from_args(&[
            "--scenario".into(),
            "dw".into(),
            "--estimator".into(),
            "rls".into(),
        ])
        .unwrap();
        let config = spec.run_config().unwrap();
        let path =
            std::env::temp_dir().join(format!("slipstream-fuzz-{}.mcap", std::process::id()));
        let mut recorder = slipstream_recorder::Recorder::create(
            &path,
            &Manifest::new(&spec, &config, Mode::Lockstep, &Default::default(), 0).to_metadata(),
            0,
        )
        .unwrap();
        slipstream_sim::run_with(&config, |r| {
            if r.measurement.tick < 1500 {
                let t = r.measurement.t_ns;
                recorder.record(&r.truth, t, 0).unwrap();
                recorder.record(&r.measurement, t, 0).unwrap();
                recorder.record(&r.estimate, t, 0).unwrap();
                recorder.record(&r.command, t, 0).unwrap();
            }
        })
        .unwrap();
        recorder.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        bytes
    })
}

/// One way of spoiling a valid input.
#[derive(Debug, Clone)]
enum Damage {
    Cut(usize),
    Flip(Vec<(usize, u8)>),
    Overwrite(usize, Vec<u8>),
    Random(Vec<u8>),
}

fn damage() -> impl Strategy<Value = Damage> {
    prop_oneof![
        any::<usize>().prop_map(Damage::Cut),
        prop::collection::vec((any::<usize>(), 1..=255u8), 1..24).prop_map(Damage::Flip),
        (any::<usize>(), prop::collection::vec(any::<u8>(), 1..64))
            .prop_map(|(at, bytes)| Damage::Overwrite(at, bytes)),
        prop::collection::vec(any::<u8>(), 0..512).prop_map(Damage::Random),
    ]
}

fn apply(valid: &[u8], damage: &Damage) -> Vec<u8> {
    let mut bytes = valid.to_vec();
    match damage {
        Damage::Cut(at) => bytes.truncate(at % (valid.len() + 1)),
        Damage::Flip(flips) => {
            for (at, mask) in flips {
                let i = at % bytes.len();
                bytes[i] ^= mask;
            }
        }
        Damage::Overwrite(at, with) => {
            let start = at % bytes.len();
            for (i, b) in with.iter().enumerate() {
                if let Some(x) = bytes.get_mut(start + i) {
                    *x = *b;
                }
            }
        }
        Damage::Random(random) => {
            // Half of them behind the MCAP magic, so the reader gets past the first check.
            bytes = if random.first().is_some_and(|b| b % 2 == 0) {
                [b"\x89MCAP0\r\n".as_slice(), random].concat()
            } else {
                random.clone()
            };
        }
    }
    bytes
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: std::env::var("PROPTEST_CASES").ok().and_then(|c| c.parse().ok()).unwrap_or(64),
        ..ProptestConfig::default()
    })]

    #[test]
    fn damaged_recordings_are_refused_not_crashed_on(damage in damage()) {
        let bytes = apply(recording(), &damage);
        // replay's reader, in memory.
        match slipstream_replay::parse(Path::new("damaged.mcap"), bytes.clone()) {
            Ok(recording) => {
                // What reads must also replay (a flipped bit inside a float is still a file).
                let _ = slipstream_replay::replay(&recording, &[slipstream_schemas::VariantCode::Rls], &|_| {});
            }
            Err(e) => prop_assert!(e.to_string().contains("damaged.mcap"), "{e}"),
        }
        // inspect and recover, from a file.
        let dir = std::env::temp_dir().join(format!("slipstream-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let input = dir.join("damaged.mcap");
        std::fs::write(&input, &bytes).unwrap();
        if let Err(e) = slipstream_recorder::inspect(&input) {
            prop_assert!(e.to_string().contains("damaged.mcap"), "{e}");
        }
        match slipstream_recorder::recover(&input, &dir.join("recovered.mcap")) {
            Ok(_) => prop_assert!(slipstream_recorder::inspect(&dir.join("recovered.mcap")).is_ok()),
            Err(e) => prop_assert!(e.to_string().contains("damaged.mcap"), "{e}"),
        }
    }

    #[test]
    fn damaged_scenario_files_get_an_error_naming_the_file(
        damage in damage(),
        name in prop::sample::select(slipstream_scenarios::SUITE),
    ) {
        let text = std::fs::read_to_string(format!("scenarios/{name}.toml")).unwrap();
        let bytes = apply(text.as_bytes(), &damage);
        let text = String::from_utf8_lossy(&bytes);
        if let Err(e) = slipstream_scenarios::parse("damaged.toml", &text) {
            prop_assert!(e.to_string().starts_with("damaged.toml"), "{e}");
        }
    }

    #[test]
    fn scenario_values_out_of_range_are_refused_with_their_field(
        speed in prop::num::f64::ANY,
        start in prop::num::f64::ANY,
        offset in prop::num::f64::ANY,
    ) {
        let text = format!(
            "name = \"x\"\nvehicle = \"reference\"\ninitial_speed_mps = {speed:?}\nstop_speed_mps = 15.0\n\
             time_limit_s = 60.0\n[[segments]]\nsurface = \"dry\"\n\
             [[sensor_faults]]\nkind = \"offset\"\nsignal = \"wheel_speed\"\noffset = {offset:?}\nstart_s = {start:?}\nend_s = 3.0\n"
        );
        match slipstream_scenarios::parse("values.toml", &text) {
            Ok(s) => {
                prop_assert!(s.initial_speed_mps.is_finite() && s.initial_speed_mps > 15.0);
                prop_assert!(s.faults[0].start_s >= 0.0 && s.faults[0].start_s < 3.0);
            }
            Err(e) => prop_assert!(e.to_string().starts_with("values.toml:"), "{e}"),
        }
    }

    #[test]
    fn damaged_model_files_get_an_error_naming_the_file(
        damage in damage(),
        dropout in any::<bool>(),
    ) {
        use slipstream_estimator::learned::{parse, SHIPPED_MLP_D, SHIPPED_MLP_S};
        let valid = if dropout { SHIPPED_MLP_D } else { SHIPPED_MLP_S };
        let bytes = apply(valid, &damage);
        match parse("damaged.safetensors", &bytes, slipstream_estimator::learned::HIDDEN) {
            Ok(mut net) => {
                // Flipped weights still make a network; it must still run.
                let _ = net.forward(&[0.1; slipstream_estimator::learned::INPUT]);
            }
            Err(e) => prop_assert!(e.to_string().contains("damaged.safetensors"), "{e}"),
        }
    }
}

/// Found by the properties above: a chunk whose content holds a record length of ~2⁶², with
/// no CRC to give it away, made the MCAP reader try to allocate it and abort the process.
#[test]
fn regression_a_chunk_with_a_huge_record_length_is_refused() {
    // A recording with uncompressed chunks and no CRCs, so the damage is plain to place.
    let mut out = Vec::new();
    {
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .calculate_chunk_crcs(false)
            .create(std::io::Cursor::new(&mut out))
            .unwrap();
        let manifest = slipstream_replay::parse(Path::new("valid.mcap"), recording().to_vec())
            .unwrap()
            .manifest;
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "slipstream.run".into(),
                metadata: manifest,
            })
            .unwrap();
        let bytes = recording();
        for message in mcap::MessageStream::new(bytes).unwrap() {
            writer.write(&message.unwrap()).unwrap();
        }
        writer.finish().unwrap();
    }
    assert!(slipstream_replay::parse(Path::new("clean.mcap"), out.clone()).is_ok());
    // The first message record (opcode 0x05) inside the first chunk (opcode 0x06): its
    // length field becomes 0x4000_0000_0000_0000. Records are opcode, u64 length, body.
    let length = |at: usize| u64::from_le_bytes(out[at + 1..at + 9].try_into().unwrap()) as usize;
    let mut at = 8; // the magic
    while out[at] != 0x06 {
        at += 9 + length(at);
    }
    // Chunk body: start and end time, uncompressed size, CRC, compression "" (u32 0), records
    // length, then the records.
    let mut inner = at + 9 + 8 + 8 + 8 + 4 + 4 + 8;
    while out[inner] != 0x05 {
        inner += 9 + length(inner);
    }
    out[inner + 1..inner + 9].copy_from_slice(&0x4000_0000_0000_0000u64.to_le_bytes());
    let err = slipstream_replay::parse(Path::new("huge.mcap"), out.clone()).unwrap_err();
    assert!(err.to_string().contains("huge.mcap"), "{err}");
    let dir =
        std::env::temp_dir().join(format!("slipstream-fuzz-regression-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("huge.mcap"), &out).unwrap();
    assert!(slipstream_recorder::inspect(&dir.join("huge.mcap")).is_err());
    assert!(slipstream_recorder::recover(&dir.join("huge.mcap"), &dir.join("out.mcap")).is_err());
}

/// Found by the properties above: bytes flipped inside a zstd chunk can decompress to garbage
/// whose record length makes the MCAP reader allocate exabytes and abort the process (the
/// chunk CRC is only checked after decompression). The same damage at fixed places.
#[test]
fn regression_flipped_bytes_inside_compressed_chunks_are_refused() {
    let valid = recording();
    let dir = std::env::temp_dir().join(format!("slipstream-fuzz-flips-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut refused = 0;
    for i in 0..200usize {
        let mut bytes = valid.to_vec();
        let at = 200 + i * 997 % (valid.len() - 400);
        bytes[at] ^= 0x5a;
        bytes[at + 1] ^= 0xa5;
        if slipstream_replay::parse(Path::new("flipped.mcap"), bytes.clone()).is_err() {
            refused += 1;
        }
        let input = dir.join("flipped.mcap");
        std::fs::write(&input, &bytes).unwrap();
        let _ = slipstream_recorder::inspect(&input);
        let _ = slipstream_recorder::recover(&input, &dir.join("out.mcap"));
    }
    assert!(
        refused > 100,
        "most flips land in chunk data and are refused: {refused}"
    );
}
