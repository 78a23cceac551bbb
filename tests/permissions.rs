//! Isolation: the shared memory and iceoryx2 files of a run are its user's alone, and another
//! user cannot open them (checked with `setpriv` when the tests run as root).

mod common;
use common::*;

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

/// Every file and folder under `dir` whose name passes `keep`.
fn entries(dir: &Path, keep: &dyn Fn(&str) -> bool, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        if path.is_dir() {
            out.push(path.clone());
            entries(&path, &|_| true, out);
        } else if keep(&name) {
            out.push(path);
        }
    }
}

#[test]
fn a_runs_shared_memory_is_its_users_alone() {
    let dir = std::env::temp_dir().join(format!("slipstream-perm-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let stack = Launched::start(
        &dir,
        &[
            "--scenario",
            "d",
            "--estimator",
            "rls",
            "--mode",
            "realtime",
        ],
        "perm.csv",
    );
    stack.wait_for_ticks(300);

    let mut files = Vec::new();
    entries(
        Path::new("/dev/shm"),
        &|n| n.starts_with("iox2_") && !n.ends_with("global_mgmt"),
        &mut files,
    );
    entries(Path::new("/tmp/iceoryx2"), &|_| true, &mut files);
    // The run's user: the owner of what this test just created.
    let uid = std::fs::metadata(&dir).unwrap().uid();
    let data: Vec<&PathBuf> = files
        .iter()
        .filter(|p| p.to_string_lossy().ends_with(".data"))
        .collect();
    assert!(
        !data.is_empty(),
        "the run's data segments are there: {files:?}"
    );
    for path in &files {
        let Ok(meta) = std::fs::metadata(path) else {
            continue; // gone meanwhile (a port closing)
        };
        let mode = meta.permissions().mode() & 0o777;
        assert_eq!(
            meta.uid(),
            uid,
            "{}: owned by the run's user",
            path.display()
        );
        if meta.is_dir() {
            // Folders: nobody else may write; the group may at most list names.
            assert_eq!(mode & 0o027, 0, "{}: mode {mode:o}", path.display());
        } else {
            assert_eq!(mode & 0o077, 0, "{}: mode {mode:o}", path.display());
        }
    }

    // Another user can neither read a data segment nor list the nodes.
    let setpriv = Path::new("/usr/bin/setpriv");
    if uid == 0 && setpriv.exists() {
        for target in [data[0].as_path(), Path::new("/tmp/iceoryx2/nodes")] {
            let listing = Command::new(setpriv)
                .args([
                    "--reuid=65534",
                    "--regid=65534",
                    "--clear-groups",
                    "head",
                    "-c",
                    "16",
                ])
                .arg(target)
                .output()
                .unwrap();
            assert!(
                !listing.status.success(),
                "user 65534 read {}",
                target.display()
            );
            assert!(
                String::from_utf8_lossy(&listing.stderr).contains("Permission denied"),
                "{}",
                String::from_utf8_lossy(&listing.stderr)
            );
        }
    } else {
        eprintln!("not root or no setpriv: the other-user check is skipped");
    }
    let (out, _) = stack.wait(Duration::from_secs(60));
    assert!(out.status.success());
}
