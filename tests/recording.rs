//! Recordings: what `run` writes, `inspect` shows and `recover` saves from a cut file.

use std::process::Command;

fn slipstream(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_slipstream"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn a_recording_cut_anywhere_is_recovered_up_to_the_cut() {
    let dir = std::env::temp_dir().join(format!("slipstream-recording-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("w.mcap");
    let out = slipstream(&[
        "run",
        "--scenario",
        "w",
        "--estimator",
        "rls",
        "--json",
        "--out",
        file.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let total: u64 = summary["recorded"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(summary["recorded"], summary["published"]);

    let inspect = slipstream(&["inspect", file.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&inspect.stdout);
    assert!(text.contains(&format!("{total} messages")), "{text}");
    assert!(
        text.contains("/plant/truth")
            && text.contains("rcl_interfaces/msg/Log")
            && text.contains("scenario_text"),
        "{text}"
    );

    let bytes = std::fs::read(&file).unwrap();
    // Offsets spread over the file, from a fixed seed so a failure can be replayed.
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    for round in 0..5 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        // The first cut is in the data section for sure.
        let cut = if round == 0 {
            bytes.len() / 3
        } else {
            bytes.len() / 10 + x as usize % (bytes.len() * 8 / 10)
        };
        let damaged = dir.join("cut.mcap");
        let recovered = dir.join("recovered.mcap");
        std::fs::write(&damaged, &bytes[..cut]).unwrap();
        let out = slipstream(&[
            "recover",
            damaged.to_str().unwrap(),
            "-o",
            recovered.to_str().unwrap(),
        ]);
        assert!(
            out.status.success(),
            "cut at {cut}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let inspect = slipstream(&["inspect", recovered.to_str().unwrap()]);
        assert!(
            inspect.status.success(),
            "cut at {cut}: {}",
            String::from_utf8_lossy(&inspect.stderr)
        );
        let text = String::from_utf8_lossy(&inspect.stdout).into_owned();
        let saved: u64 = text
            .split(" messages")
            .next()
            .unwrap()
            .rsplit(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        // A cut in the summary section loses nothing; one in the data loses the open chunk.
        assert!(
            saved > 0 && saved <= total,
            "cut at {cut} of {}: {saved} of {total}\n{text}",
            bytes.len()
        );
        if cut < bytes.len() / 2 {
            assert!(
                saved < total,
                "cut at {cut} of {}: {saved} of {total}",
                bytes.len()
            );
        }
        assert!(
            text.contains("scenario_text"),
            "the manifest survives: {text}"
        );
    }
    let err = slipstream(&["inspect", dir.join("missing.mcap").to_str().unwrap()]);
    assert!(!err.status.success() && String::from_utf8_lossy(&err.stderr).contains("missing.mcap"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The Foxglove layout plots fields that exist: every path is `topic.field` of a schema.
#[test]
fn foxglove_layout_plots_fields_that_exist() {
    use slipstream_schemas::{Command, Estimate, Measurement, Sample, Timing, Truth};
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/foxglove/slipstream-layout.json"
    ))
    .unwrap();
    let layout: serde_json::Value = serde_json::from_str(&text).unwrap();
    let schemas = [
        (Measurement::TOPIC, Measurement::ROS2MSG),
        (Truth::TOPIC, Truth::ROS2MSG),
        (Estimate::TOPIC, Estimate::ROS2MSG),
        (Command::TOPIC, Command::ROS2MSG),
        (Timing::TOPIC, Timing::ROS2MSG),
    ];
    let mut plotted = 0;
    for (id, panel) in layout["configById"].as_object().unwrap() {
        for path in panel["paths"].as_array().into_iter().flatten() {
            let value = path["value"].as_str().unwrap();
            let (topic, field) = value.rsplit_once('.').unwrap();
            let (_, schema) = schemas
                .iter()
                .find(|(t, _)| *t == topic)
                .unwrap_or_else(|| panic!("{id}: no topic {topic}"));
            assert!(
                schema
                    .lines()
                    .any(|l| l.split_whitespace().nth(1) == Some(field)),
                "{id}: {topic} has no field {field}"
            );
            plotted += 1;
        }
    }
    assert!(plotted >= 10);
    assert_eq!(
        layout["configById"]["RosOut!log"]["topicToRender"],
        "/stack/log"
    );
    // Every panel placed in the layout tree is configured.
    fn leaves(node: &serde_json::Value, out: &mut Vec<String>) {
        match node {
            serde_json::Value::String(s) => out.push(s.clone()),
            other => ["first", "second"]
                .iter()
                .for_each(|k| leaves(&other[*k], out)),
        }
    }
    let mut placed = Vec::new();
    leaves(&layout["layout"], &mut placed);
    for id in &placed {
        assert!(
            layout["configById"].get(id).is_some(),
            "{id} placed but not configured"
        );
    }
    assert_eq!(
        placed.len(),
        layout["configById"].as_object().unwrap().len()
    );
}
