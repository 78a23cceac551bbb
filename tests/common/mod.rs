//! Helpers of the process-level tests: processes, shared-memory files, waiting.

#![allow(dead_code)]

use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The JSON a successful command printed; its stderr if it failed.
pub fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Files iceoryx2 keeps per node and service (the global management segment stays).
pub fn iceoryx_files() -> usize {
    let count = |dir: &Path| walk(dir);
    count(Path::new("/tmp/iceoryx2"))
        + std::fs::read_dir("/dev/shm").map_or(0, |d| {
            d.filter_map(|e| e.ok())
                .filter(|e| !e.file_name().to_string_lossy().ends_with("global_mgmt"))
                .count()
        })
}

/// The same files by name, for a failure message.
pub fn iceoryx_listing() -> Vec<String> {
    let mut names = Vec::new();
    list(Path::new("/tmp/iceoryx2"), &mut names);
    list(Path::new("/dev/shm"), &mut names);
    names
}

pub fn list(dir: &Path, names: &mut Vec<String>) {
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        if entry.path().is_dir() {
            list(&entry.path(), names);
        } else {
            names.push(entry.path().display().to_string());
        }
    }
}

pub fn walk(dir: &Path) -> usize {
    std::fs::read_dir(dir).map_or(0, |entries| {
        entries
            .filter_map(|e| e.ok())
            .map(|e| {
                if e.path().is_dir() {
                    walk(&e.path())
                } else {
                    1
                }
            })
            .sum()
    })
}

/// Live processes as (pid, parent pid, program name as `ps -f` shows it).
pub fn processes() -> Vec<(u32, u32, String)> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().filter_map(|e| e.ok()) {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let (Ok(stat), Ok(cmdline)) = (
            std::fs::read_to_string(format!("/proc/{pid}/stat")),
            std::fs::read(format!("/proc/{pid}/cmdline")),
        ) else {
            continue;
        };
        // pid (comm) state ppid …
        let Some((_, rest)) = stat.rsplit_once(") ") else {
            continue;
        };
        let mut fields = rest.split_whitespace();
        let (state, ppid) = (
            fields.next(),
            fields.next().and_then(|p| p.parse::<u32>().ok()),
        );
        let program = cmdline.split(|b| *b == 0).next().map(|a| {
            String::from_utf8_lossy(a)
                .rsplit('/')
                .next()
                .unwrap_or("")
                .to_owned()
        });
        if let (Some(state), Some(ppid), Some(program)) = (state, ppid, program) {
            if state != "Z" {
                found.push((pid, ppid, program));
            }
        }
    }
    found
}

/// Processes whose parent is `pid`, with their program name.
pub fn children_of(pid: u32) -> Vec<(u32, String)> {
    processes()
        .into_iter()
        .filter(|(_, ppid, _)| *ppid == pid)
        .map(|(p, _, n)| (p, n))
        .collect()
}

/// The program names of the stack's three loop processes.
const SERVICES: [&str; 3] = [
    "slipstream-plant",
    "slipstream-estimator",
    "slipstream-controller",
];

pub fn service_processes() -> Vec<(u32, String)> {
    processes()
        .into_iter()
        .filter(|(_, _, n)| SERVICES.contains(&n.as_str()))
        .map(|(p, _, n)| (p, n))
        .collect()
}

/// After a stack has ended (`what` says how): no service process is left, and iceoryx2 holds
/// no more files than the `before` of [`iceoryx_files`] taken before it started.
pub fn assert_cleaned_up(what: impl std::fmt::Display, before: usize) {
    assert!(
        service_processes().is_empty(),
        "{what}: orphans left: {:?}",
        service_processes()
    );
    assert!(
        iceoryx_files() <= before,
        "{what}: shared memory left behind: {:?}",
        iceoryx_listing()
    );
}

/// Kills a launcher and its services if a test fails half-way, so the next test starts clean.
pub struct Guard(pub u32);

impl Drop for Guard {
    fn drop(&mut self) {
        for (pid, _) in children_of(self.0) {
            let _ = Command::new("kill")
                .args(["-9", &pid.to_string()])
                .stderr(Stdio::null())
                .status();
        }
        let _ = Command::new("kill")
            .args(["-9", &self.0.to_string()])
            .stderr(Stdio::null())
            .status();
    }
}

/// Waits until the launcher `child` has its three services and the recorder.
pub fn wait_for_services(child: &Child) -> Vec<(u32, String)> {
    let until = Instant::now() + Duration::from_secs(20);
    loop {
        let kids = children_of(child.id());
        // A child caught between fork and exec still shows the launcher's name, or part of
        // it ("slipst" has been seen): wait until every child has a service's name.
        let named = |name: &str| name == "slipstream-recorder" || SERVICES.contains(&name);
        if kids.len() == 4 && kids.iter().all(|(_, name)| named(name)) {
            return kids;
        }
        assert!(Instant::now() < until, "services did not start: {kids:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits until the run writing the `--trace` file `path` has completed at least `ticks` ticks
/// (the observer writes a row per complete tick, in blocks of a few dozen): the state "the
/// run is under way", instead of a guessed sleep. The 60 s limit only guards a hang.
pub fn wait_for_ticks(path: &Path, ticks: usize) {
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        let rows = traced_ticks(path);
        if rows >= ticks {
            return;
        }
        assert!(
            Instant::now() < until,
            "{}: only {rows} of {ticks} ticks after 60 s",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// How many tick rows the trace at `path` holds so far (the writer buffers, so the run itself
/// is up to a buffer's worth of rows ahead of this).
pub fn traced_ticks(path: &Path) -> usize {
    std::fs::read(path)
        .map(|b| b.iter().filter(|c| **c == b'\n').count().saturating_sub(1))
        .unwrap_or(0)
}

/// Waits for `child` up to `limit`, reading its stdout and stderr all the while (a child that
/// writes more than a pipe holds would otherwise block on the full pipe and never end).
pub fn wait_with_timeout(mut child: Child, limit: Duration) -> (Output, Duration) {
    use std::io::Read;
    fn drain(pipe: Option<impl Read + Send + 'static>) -> std::thread::JoinHandle<Vec<u8>> {
        std::thread::spawn(move || {
            let mut bytes = Vec::new();
            if let Some(mut pipe) = pipe {
                let _ = pipe.read_to_end(&mut bytes);
            }
            bytes
        })
    }
    let (stdout, stderr) = (drain(child.stdout.take()), drain(child.stderr.take()));
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if start.elapsed() >= limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("launcher still running after {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let output = Output {
        status,
        stdout: stdout.join().unwrap(),
        stderr: stderr.join().unwrap(),
    };
    (output, start.elapsed())
}

/// Sends the signal `kill` calls `name` (`-9`, `-STOP`, `-INT`, …) to `pid`; a process that is
/// already gone is not an error.
pub fn signal(pid: impl std::fmt::Display, name: &str) {
    std::process::Command::new("kill")
        .args([name, &pid.to_string()])
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap();
}

/// Stops `pid` (SIGSTOP) for `how_long`, then lets it go on (SIGCONT).
pub fn pause(pid: impl std::fmt::Display, how_long: Duration) {
    let pid = pid.to_string();
    signal(&pid, "-STOP");
    std::thread::sleep(how_long);
    signal(&pid, "-CONT");
}

/// A stack a test launched, `slipstream run ARGS --trace TRACE` in a folder, with its output
/// piped: the launcher, its services by process name, and the trace that says how far the run
/// is. If the test fails half-way, the launcher and its services are killed.
pub struct Launched {
    launcher: Child,
    _guard: Guard,
    pub services: Vec<(u32, String)>,
    pub trace: std::path::PathBuf,
}

impl Launched {
    /// Launches the run and waits until its services and recorder are up.
    pub fn start(dir: &Path, args: &[&str], trace: &str) -> Self {
        std::fs::create_dir_all(dir).unwrap();
        let launcher = Command::new(env!("CARGO_BIN_EXE_slipstream"))
            .current_dir(dir)
            .arg("run")
            .args(args)
            .args(["--trace", trace])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let guard = Guard(launcher.id());
        let services = wait_for_services(&launcher);
        Self {
            launcher,
            _guard: guard,
            services,
            trace: dir.join(trace),
        }
    }

    pub fn launcher_pid(&self) -> u32 {
        self.launcher.id()
    }

    /// The pid of the service whose process is called `name` (`slipstream-plant`, …).
    pub fn pid(&self, name: &str) -> u32 {
        self.services
            .iter()
            .find(|(_, n)| n == name)
            .unwrap_or_else(|| panic!("no {name} among {:?}", self.services))
            .0
    }

    /// Waits until the run has traced `ticks` ticks.
    pub fn wait_for_ticks(&self, ticks: usize) {
        wait_for_ticks(&self.trace, ticks);
    }

    /// The ticks traced so far.
    pub fn traced_ticks(&self) -> usize {
        traced_ticks(&self.trace)
    }

    /// Sends a `kill` signal (`-9`, `-TERM`, …) to the service `name`.
    pub fn signal(&self, name: &str, signal_name: &str) {
        signal(self.pid(name), signal_name);
    }

    /// Stops the service `name` for `how_long`, then lets it go on.
    pub fn pause(&self, name: &str, how_long: Duration) {
        pause(self.pid(name), how_long);
    }

    /// Waits for the run to end (draining its output), up to `limit`.
    pub fn wait(self, limit: Duration) -> (Output, Duration) {
        wait_with_timeout(self.launcher, limit)
    }
}
