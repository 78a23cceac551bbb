//! The suite loads as docs/scenarios.md#the-suite describes it, and each class of bad file gets a located error.

use slipstream_plant::Basis;
use slipstream_scenarios::{builtin, load, parse, suite, ScenarioError, SUITE};
use slipstream_schemas::{LoopMode, SurfaceCode};

const GOOD: &str = r#"name = "custom"
vehicle = "reference"
initial_speed_mps = 80.0
stop_speed_mps = 15.0
time_limit_s = 60.0

[[segments]]
surface = "dry"
end_s = 3.0

[[segments]]
surface = "snow"
start_s = 3.0
"#;

/// The error of a bad file: (line, field, message).
fn error_of(text: &str) -> (usize, String, String) {
    match parse("bad.toml", text) {
        Err(ScenarioError::Invalid {
            file,
            line,
            field,
            message,
            ..
        }) => {
            assert_eq!(file, "bad.toml");
            (line, field, message)
        }
        other => panic!("expected a located error, got {other:?}"),
    }
}

#[test]
fn all_seventeen_scenarios_load_with_the_spec_segments() {
    let scenarios = suite().unwrap();
    assert_eq!(scenarios.len(), 17);
    assert_eq!(SUITE.len(), 17);
    use SurfaceCode::{DryAsphalt as D, Snow as S, WetAsphalt as W};
    let expected: &[(&str, &[(SurfaceCode, f64)])] = &[
        ("d", &[(D, 0.0)]),
        ("w", &[(W, 0.0)]),
        ("s", &[(S, 0.0)]),
        ("dsd", &[(D, 0.0), (S, 2.0), (D, 4.0)]),
        ("sds", &[(S, 0.0), (D, 2.0), (S, 6.0)]),
        ("wdw", &[(W, 0.0), (D, 3.0), (W, 6.0)]),
        ("dwd", &[(D, 0.0), (W, 3.0), (D, 6.0)]),
        ("wsw", &[(W, 0.0), (S, 4.0), (W, 7.0)]),
        ("sws", &[(S, 0.0), (W, 4.0), (S, 8.0)]),
        ("swd", &[(S, 0.0), (W, 3.0), (D, 6.0)]),
        ("wds", &[(W, 0.0), (D, 3.0), (S, 5.0)]),
        ("dsw", &[(D, 0.0), (S, 3.0), (W, 6.0)]),
        ("sdw", &[(S, 0.0), (D, 4.0), (W, 7.0)]),
        ("wsd", &[(W, 0.0), (S, 4.0), (D, 7.0)]),
        ("dws", &[(D, 0.0), (W, 3.0), (S, 5.0)]),
        ("ds", &[(D, 0.0), (S, 3.0)]),
        ("dw", &[(D, 0.0), (W, 3.0)]),
    ];
    for (scenario, (name, segments)) in scenarios.iter().zip(expected) {
        assert_eq!(&scenario.name, name);
        assert_eq!(scenario.runway.basis(), Basis::Time);
        let got: Vec<_> = scenario
            .runway
            .segments()
            .iter()
            .map(|s| (s.surface, s.start))
            .collect();
        assert_eq!(&got, segments, "{name}");
        assert_eq!(
            scenario.runway.segments().last().unwrap().end,
            None,
            "{name}"
        );
        assert_eq!(
            (scenario.initial_speed_mps, scenario.stop_speed_mps),
            (80.0, 15.0)
        );
        assert_eq!(scenario.vehicle_profile, "reference");
        assert_eq!(scenario.loop_mode, LoopMode::Closed);
        assert_eq!(scenario.file, format!("scenarios/{name}.toml"));
    }
}

#[test]
fn a_file_on_disk_loads_and_unknown_names_list_the_suite() {
    let dir = std::env::temp_dir().join(format!("slipstream-scenario-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("custom.toml");
    std::fs::write(
        &path,
        GOOD.replace(
            "surface = \"snow\"",
            "pacejka = { b = 10.0, c = 1.9, d = 1.0, e = 0.97 }",
        ),
    )
    .unwrap();
    let scenario = load(path.to_str().unwrap()).unwrap();
    assert_eq!(scenario.runway.segments()[1].surface, SurfaceCode::Custom);
    assert_eq!(scenario.vehicle.mass_kg, 800.0);
    std::fs::remove_dir_all(&dir).unwrap();

    let err = load("icy").unwrap_err().to_string();
    assert!(
        err.contains("unknown scenario `icy`") && err.contains("d, w, s, dsd"),
        "{err}"
    );
    let err = load("missing/file.toml").unwrap_err().to_string();
    assert!(
        err.contains("cannot read scenario file missing/file.toml"),
        "{err}"
    );
    assert_eq!(builtin("dws").unwrap(), load("dws").unwrap());
}

#[test]
fn positions_work_as_segment_bounds() {
    let text = GOOD
        .replace("end_s = 3.0", "end_m = 150.0")
        .replace("start_s = 3.0", "start_m = 150.0");
    let scenario = parse("by-position.toml", &text).unwrap();
    assert_eq!(scenario.runway.basis(), Basis::Position);
    let mixed = GOOD.replace("start_s = 3.0", "start_m = 150.0");
    let (line, _, message) = error_of(&mixed);
    assert_eq!(line, 7);
    assert!(message.contains("not both"), "{message}");
}

#[test]
fn unknown_surface_is_named_with_the_valid_ones() {
    let (line, field, message) = error_of(&GOOD.replace("\"snow\"", "\"ice\""));
    assert_eq!((line, field.as_str()), (12, "segments[1].surface"));
    assert!(
        message.contains("unknown surface `ice`")
            && message.contains("dry, dry-cobblestone, wet, snow"),
        "{message}"
    );
}

#[test]
fn overlapping_segments_are_refused() {
    let (line, field, message) = error_of(&GOOD.replace("start_s = 3.0", "start_s = 2.5"));
    assert_eq!((line, field.as_str()), (13, "segments[1].start_s"));
    assert!(message.contains("overlap"), "{message}");
    let (_, field, message) = error_of(&GOOD.replace("start_s = 3.0", "start_s = 3.5"));
    assert_eq!(field, "segments[1].start_s");
    assert!(message.contains("gap"), "{message}");
}

#[test]
fn missing_field_is_named() {
    let (line, field, message) = error_of(&GOOD.replace("stop_speed_mps = 15.0\n", ""));
    assert_eq!(field, "stop_speed_mps");
    assert!(message.contains("missing field"), "{message}");
    assert!(line >= 1);
    let (_, field, message) = error_of(&GOOD.replace("surface = \"dry\"\n", ""));
    assert_eq!(field, "segments[0].surface");
    assert!(message.contains("exactly one of"), "{message}");
}

#[test]
fn wrong_type_is_named() {
    let (line, field, message) =
        error_of(&GOOD.replace("initial_speed_mps = 80.0", "initial_speed_mps = \"fast\""));
    assert_eq!((line, field.as_str()), (3, "initial_speed_mps"));
    assert!(message.contains("invalid type"), "{message}");
    let (line, field, _) = error_of(&GOOD.replace("end_s = 3.0", "end_s = [3]"));
    assert_eq!((line, field.as_str()), (9, "segments[0].end_s"));
}

#[test]
fn negative_speed_is_refused() {
    let (line, field, message) =
        error_of(&GOOD.replace("initial_speed_mps = 80.0", "initial_speed_mps = -80.0"));
    assert_eq!((line, field.as_str()), (3, "initial_speed_mps"));
    assert!(message.contains("positive"), "{message}");
    let (_, field, message) =
        error_of(&GOOD.replace("stop_speed_mps = 15.0", "stop_speed_mps = 90.0"));
    assert_eq!(field, "stop_speed_mps");
    assert!(message.contains("below the initial speed"), "{message}");
}

#[test]
fn other_bad_values_are_located_too() {
    let (_, field, message) =
        error_of(&GOOD.replace("vehicle = \"reference\"", "vehicle = \"jumbo\""));
    assert_eq!(field, "vehicle");
    assert!(message.contains("paper-text, reference"), "{message}");
    let (_, field, message) =
        error_of(&GOOD.replace("time_limit_s = 60.0", "time_limit_s = 60.0\nspeed = 3"));
    assert_eq!(field, "speed");
    assert!(message.contains("unknown field"), "{message}");
    let (line, _, message) = error_of("name = \"x\"\nvehicle = \n");
    assert_eq!(line, 2);
    assert!(!message.is_empty());
    let full = parse("bad.toml", &GOOD.replace("\"snow\"", "\"ice\""))
        .unwrap_err()
        .to_string();
    assert!(
        full.starts_with("bad.toml:12:11: field `segments[1].surface`: unknown surface"),
        "{full}"
    );
}

#[test]
fn vehicle_profiles_match_the_library_constants() {
    use slipstream_plant::Vehicle;
    let reference = parse("a.toml", GOOD).unwrap().vehicle;
    assert_eq!(reference, Vehicle::REFERENCE);
    let paper = parse("a.toml", &GOOD.replace("\"reference\"", "\"paper-text\""))
        .unwrap()
        .vehicle;
    assert_eq!(paper, Vehicle::PAPER_TEXT);
}
