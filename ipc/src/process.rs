//! What a process of the stack asks of the operating system: to end with its launcher, to be
//! scheduled ahead of ordinary work, to stop a child.

use nix::errno::Errno;
use nix::sys::mman::{mlockall, MlockAllFlags};
use nix::sys::signal::{kill, Signal};
use nix::unistd::{getppid, Pid};

/// Environment variable in which the launcher tells a child its pid, for [`die_with_parent`].
pub const PARENT_PID_VAR: &str = "SLIPSTREAM_LAUNCHER_PID";

/// Makes the process end (SIGTERM) with its launcher, whatever kills the launcher. A launcher
/// that died before the request took effect has left the process with a new parent, which no
/// death signal will announce: the process then ends at once. The launcher's pid comes from
/// [`PARENT_PID_VAR`]; without it, the parent at the time of the call is taken.
pub fn die_with_parent() {
    let expected = std::env::var(PARENT_PID_VAR)
        .ok()
        .and_then(|p| p.parse().ok())
        .map_or_else(getppid, Pid::from_raw);
    if nix::sys::prctl::set_pdeathsig(Signal::SIGTERM).is_err() {
        return;
    }
    if getppid() != expected {
        eprintln!("slipstream: the launcher (pid {expected}) is gone; exiting");
        std::process::exit(i32::from(TERMINATED_EXIT_CODE));
    }
}

/// Exit code of a process stopped by SIGTERM or SIGINT: 128 + SIGTERM, as shells report it.
pub const TERMINATED_EXIT_CODE: u8 = 143;

/// What [`realtime_scheduling`] could not get.
#[derive(Debug)]
pub struct SchedulingRefused {
    pub what: &'static str,
    pub error: nix::Error,
}

/// SCHED_FIFO at `priority` and all memory locked, so that a wake-up is not queued behind
/// ordinary work and no page fault lands on the 1 kHz path. Returns what the machine refused.
pub fn realtime_scheduling(priority: i32) -> Result<(), SchedulingRefused> {
    // nix has no wrapper for sched_setscheduler(2); its libc re-export is the one call left.
    let param = nix::libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: sched_setscheduler on this process (pid 0) with a valid, initialised parameter.
    let set = unsafe { nix::libc::sched_setscheduler(0, nix::libc::SCHED_FIFO, &param) };
    Errno::result(set).map_err(|error| SchedulingRefused {
        what: "real-time priority",
        error,
    })?;
    mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE).map_err(|error| {
        SchedulingRefused {
            what: "locked memory",
            error,
        }
    })
}

/// Asks a child to stop (SIGTERM); one that has already gone is not an error.
pub fn terminate(pid: u32) {
    if let Ok(pid) = i32::try_from(pid) {
        let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
    }
}

/// The name of a signal number, as the launcher reports a death (`SIGKILL`).
pub fn signal_name(signal: i32) -> &'static str {
    Signal::try_from(signal).map_or("signal", Signal::as_str)
}
