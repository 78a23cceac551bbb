//! The crate graph keeps its promises: the main build links no training stack, replay links no
//! IPC, the recorder links the IPC layer and not the services, the algorithm libraries link no
//! simulator, only the IPC layer (and the sample types' derive) names iceoryx2, and only the
//! live bridge, outside the default build, links Foxglove's SDK (and tokio with it), and the
//! workspace is layered by folder — schemas, then `libs/`, then the run, then the processes and
//! offline tools, then `studies/`, then the command — with no dependency running back up.

use std::process::Command;

/// Crate names, one per line of `cargo tree -e EDGES` with `args` (default features).
fn cargo_tree(edges: &str, args: &[&str]) -> Vec<String> {
    let out = Command::new(env!("CARGO"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["tree", "--offline", "--locked", "-e", edges])
        .args(["--prefix", "none", "--format", "{p}"])
        .args(args)
        .output()
        .expect("cargo tree runs");
    assert!(
        out.status.success(),
        "cargo tree {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_owned))
        .collect()
}

/// `package`'s normal dependencies with its default features (and `extra` arguments).
fn tree(package: &str, extra: &[&str]) -> Vec<String> {
    cargo_tree("normal", &[&["-p", package], extra].concat())
}

fn links(package: &str, dependency: &str) -> bool {
    tree(package, &[]).iter().any(|c| c == dependency)
}

#[test]
fn default_binaries_link_no_candle() {
    for package in ["slipstream", "slipstream-services", "slipstream-recorder"] {
        assert!(
            !links(package, "candle-core"),
            "{package} links candle-core"
        );
    }
    // Nor do the tests and benches without the feature (`cargo bench --bench ipc` builds
    // without candle): what compares against it reaches it through the training crate.
    let dev = cargo_tree("normal,dev", &["-p", "slipstream"]);
    assert!(
        !dev.iter().any(|c| c == "candle-core"),
        "the dev-dependencies link candle"
    );
    // The feature does bring it, so the check above looks where candle would be.
    assert!(tree("slipstream", &["--features", "train"])
        .iter()
        .any(|c| c == "candle-core"));
}

#[test]
fn only_the_live_bridge_links_foxglove_and_the_default_build_leaves_it_out() {
    for package in ["slipstream", "slipstream-services", "slipstream-recorder"] {
        let deps = tree(package, &[]);
        for heavy in ["foxglove", "tokio", "slipstream-live"] {
            assert!(!deps.iter().any(|c| c == heavy), "{package} links {heavy}");
        }
    }
    assert!(links("slipstream-live", "foxglove"));
    // No TLS stack: the SDK's default features are off.
    let live = tree("slipstream-live", &[]);
    for tls in ["rustls", "aws-lc-rs", "tokio-rustls"] {
        assert!(
            !live.iter().any(|c| c == tls),
            "slipstream-live links {tls}"
        );
    }
    let manifest =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml")).unwrap();
    let members = manifest
        .split("default-members = [")
        .nth(1)
        .and_then(|rest| rest.split(']').next())
        .unwrap();
    assert!(!members.contains("live"), "default-members: {members}");
}

#[test]
fn replay_links_no_iceoryx2_and_the_recorder_no_services() {
    assert!(!links("slipstream-replay", "iceoryx2"));
    assert!(!links("slipstream-replay", "slipstream-ipc"));
    assert!(!links("slipstream-recorder", "slipstream-services"));
    assert!(links("slipstream-recorder", "slipstream-ipc"));
}

#[test]
fn estimator_and_controller_link_no_simulator() {
    for package in ["slipstream-estimator", "slipstream-controller"] {
        let deps = tree(package, &[]);
        assert!(
            !deps.iter().any(|c| c == "slipstream-plant"),
            "{package}: {deps:?}"
        );
        assert!(
            deps.iter().any(|c| c == "slipstream-vehicle"),
            "{package}: {deps:?}"
        );
    }
}

#[test]
fn only_the_ipc_layer_names_iceoryx2() {
    let dependents: Vec<String> =
        cargo_tree("normal", &["--workspace", "-i", "iceoryx2", "--depth", "1"])
            .into_iter()
            .filter(|c| c != "iceoryx2")
            .collect();
    assert!(!dependents.is_empty());
    for crate_name in &dependents {
        assert!(
            crate_name == "slipstream-ipc" || crate_name == "slipstream-schemas",
            "{crate_name} depends on iceoryx2 directly: {dependents:?}"
        );
    }
}

/// The layer of a workspace crate, from its folder (bottom up).
fn layer(manifest_dir: &str) -> (usize, &'static str) {
    let first = manifest_dir.split('/').next().unwrap_or("");
    match first {
        "schemas" => (0, "schemas"),
        "libs" => (1, "libs/ (algorithms)"),
        "scenarios" | "sim" | "run" => (2, "the run (scenarios, sim, run)"),
        "ipc" | "services" | "recorder" | "replay" | "live" => (
            3,
            "processes and offline tools (ipc, services, recorder, replay, live)",
        ),
        "studies" => (4, "studies/"),
        "" => (5, "the command"),
        other => panic!("{manifest_dir}: a crate in `{other}/`, which has no layer here yet"),
    }
}

#[test]
fn no_dependency_runs_back_up_a_layer() {
    let out = Command::new(env!("CARGO"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "metadata",
            "--no-deps",
            "--offline",
            "--format-version",
            "1",
        ])
        .output()
        .expect("cargo metadata runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let metadata: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let root = metadata["workspace_root"].as_str().unwrap().to_owned();
    let packages = metadata["packages"].as_array().unwrap();
    let dir_of = |manifest: &str| -> String {
        let dir = std::path::Path::new(manifest).parent().unwrap();
        dir.strip_prefix(&root)
            .unwrap()
            .to_string_lossy()
            .into_owned()
    };
    let layers: std::collections::BTreeMap<String, (usize, &str, String)> = packages
        .iter()
        .map(|p| {
            let dir = dir_of(p["manifest_path"].as_str().unwrap());
            let (n, name) = layer(&dir);
            (p["name"].as_str().unwrap().to_owned(), (n, name, dir))
        })
        .collect();
    assert!(layers.len() >= 15, "{layers:?}");
    let mut back_up = Vec::new();
    for p in packages {
        let name = p["name"].as_str().unwrap();
        let (own, own_layer, dir) = &layers[name];
        for dep in p["dependencies"].as_array().unwrap() {
            // Normal and build dependencies; a test may use what sits above it.
            if dep["kind"].as_str() == Some("dev") {
                continue;
            }
            let Some((theirs, their_layer, their_dir)) = layers.get(dep["name"].as_str().unwrap())
            else {
                continue;
            };
            if theirs > own {
                back_up.push(format!(
                    "{name} ({dir}, {own_layer}) depends on {} ({their_dir}, {their_layer})",
                    dep["name"]
                ));
            }
        }
    }
    assert!(
        back_up.is_empty(),
        "dependencies that run back up a layer:\n{}",
        back_up.join("\n")
    );
    // The algorithms in particular: only each other and the sample types.
    for (name, (n, _, dir)) in &layers {
        if *n == 1 {
            assert!(dir.starts_with("libs/"), "{name} in {dir}");
        }
    }
}
