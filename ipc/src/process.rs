//! What a process of the stack asks of the operating system: to end with its launcher, to be
//! scheduled ahead of ordinary work, to stop a child.

use nix::errno::Errno;
use nix::sys::mman::{mlockall, MlockAllFlags};
use nix::sys::signal::{kill, Signal};
use nix::unistd::{getppid, Pid};

/// How long the calling thread has waited for a core while ready to run, so far [ns]: the
/// second field of `/proc/thread-self/schedstat`. It grows when the thread is preempted and
/// when its wake-up finds every core busy. The file is opened once and read in place with one
/// `pread` a call (procfs renders the whole line each time), into a fixed buffer.
pub struct RunDelay {
    file: Option<std::fs::File>,
    text: [u8; 96],
    len: usize,
}

impl RunDelay {
    /// For the calling thread (only that thread should read it).
    pub fn of_this_thread() -> Self {
        Self {
            file: std::fs::File::open("/proc/thread-self/schedstat").ok(),
            text: [0; 96],
            len: 0,
        }
    }

    /// 0 where the kernel does not report it.
    pub fn read(&mut self) -> u64 {
        use std::os::unix::fs::FileExt;
        let Some(file) = &self.file else {
            return 0;
        };
        self.len = file.read_at(&mut self.text, 0).unwrap_or(0);
        std::str::from_utf8(&self.text[..self.len])
            .ok()
            .and_then(|t| t.split_whitespace().nth(1))
            .and_then(|v| v.parse().ok())
            .unwrap_or(0)
    }
}

/// The host's steal time so far [clock ticks of /proc/stat, usually 10 ms]: time this virtual
/// machine was ready to run but its hypervisor ran something else. `None` where the kernel
/// does not report it.
pub fn steal_ticks() -> Option<u64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    // cpu  user nice system idle iowait irq softirq steal …
    stat.lines().next()?.split_whitespace().nth(8)?.parse().ok()
}

/// The argument in which the launcher tells a child its pid, for [`die_with_parent`].
pub const LAUNCHER_PID_ARG: &str = "--launcher-pid";

/// Makes the process end (SIGTERM) with its launcher, whatever kills the launcher. A launcher
/// that died before the request took effect has left the process with a new parent, which no
/// death signal will announce: the process then ends at once. `launcher_pid` is what the
/// launcher passed as [`LAUNCHER_PID_ARG`]; without it, the parent at the time of the call is
/// taken.
pub fn die_with_parent(launcher_pid: Option<i32>) {
    let expected = launcher_pid.map_or_else(getppid, Pid::from_raw);
    if nix::sys::prctl::set_pdeathsig(Signal::SIGTERM).is_err() {
        return;
    }
    if getppid() != expected {
        eprintln!("slipstream: the launcher (pid {expected}) is gone; exiting");
        std::process::exit(i32::from(TERMINATED_EXIT_CODE));
    }
}

/// Makes the process `command` starts get SIGTERM when this one dies ([`die_with_parent`] for a
/// program that cannot call it itself: an estimator command), and run on the cores of `pin`.
pub fn end_with_this_process(command: &mut std::process::Command, pin: Option<nix::sched::CpuSet>) {
    use std::os::unix::process::CommandExt;
    // SAFETY: prctl(2) and sched_setaffinity(2) are async-signal-safe, and the closure touches
    // nothing else between fork and exec (the set was computed before the fork); both settings
    // survive the exec.
    unsafe {
        command.pre_exec(move || {
            nix::sys::prctl::set_pdeathsig(Signal::SIGTERM).map_err(std::io::Error::from)?;
            if let Some(set) = &pin {
                let _ = nix::sched::sched_setaffinity(Pid::from_raw(0), set);
            }
            Ok(())
        });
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

/// CPU time this process has used so far, user and system, all threads.
pub fn cpu_time() -> std::time::Duration {
    use nix::sys::resource::{getrusage, UsageWho};
    getrusage(UsageWho::RUSAGE_SELF).map_or(std::time::Duration::ZERO, |u| {
        let t = |tv: nix::sys::time::TimeVal| {
            std::time::Duration::new(tv.tv_sec() as u64, tv.tv_usec() as u32 * 1000)
        };
        t(u.user_time()) + t(u.system_time())
    })
}

/// Where a process of a realtime run goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Placement {
    /// The plant, the estimator and the controller: together on one core, the last this process
    /// may use. At SCHED_FIFO, each a step above the one that wakes it, every hop is then a
    /// preemption on the same core, with no wake-up sent across cores (BENCHMARKS.md,
    /// "Scheduling").
    Loop,
    /// The observers (the launcher's, the recorder, the live view): the other cores.
    Observer,
}

/// Pins the calling thread (and the threads it starts from now on) to `cores` if given (a
/// run's `--affinity`), else as `placement` says. With fewer than two cores to choose from, the
/// default placement leaves the thread where it is.
pub fn place(placement: Placement, cores: Option<&[usize]>) {
    if let Some(set) = placement_set(placement, cores) {
        let _ = nix::sched::sched_setaffinity(Pid::from_raw(0), &set);
    }
}

/// The cores [`place`] pins to, as a set (`None`: leave the thread where it is). Computed before a
/// fork, it lets a child be placed between fork and exec without allocating.
pub fn placement_set(placement: Placement, cores: Option<&[usize]>) -> Option<nix::sched::CpuSet> {
    if let Some(cores) = cores {
        return core_set(cores);
    }
    let mut set = nix::sched::CpuSet::new();
    let allowed = nix::sched::sched_getaffinity(Pid::from_raw(0)).ok()?;
    let cores: Vec<usize> = (0..nix::sched::CpuSet::count())
        .filter(|&c| allowed.is_set(c).unwrap_or(false))
        .collect();
    let (&last, others) = cores
        .split_last()
        .filter(|(_, others)| !others.is_empty())?;
    match placement {
        Placement::Loop => {
            let _ = set.set(last);
        }
        Placement::Observer => {
            for &c in others {
                let _ = set.set(c);
            }
        }
    }
    Some(set)
}

/// Pins the calling thread to `cores` (those the machine has; none valid leaves it as it is).
pub fn pin(cores: &[usize]) {
    if let Some(set) = core_set(cores) {
        let _ = nix::sched::sched_setaffinity(Pid::from_raw(0), &set);
    }
}

/// `cores` as a set, leaving out those the machine does not have; `None` if none is left.
fn core_set(cores: &[usize]) -> Option<nix::sched::CpuSet> {
    let mut set = nix::sched::CpuSet::new();
    let mut any = false;
    for &core in cores {
        any |= set.set(core).is_ok();
    }
    any.then_some(set)
}

/// A timerfd on CLOCK_MONOTONIC (the clock of `Instant`) that sleeps to an absolute time.
pub struct TickTimer(nix::sys::timerfd::TimerFd);

impl TickTimer {
    pub fn new() -> Option<Self> {
        use nix::sys::timerfd::{ClockId, TimerFd, TimerFlags};
        TimerFd::new(ClockId::CLOCK_MONOTONIC, TimerFlags::empty())
            .ok()
            .map(Self)
    }

    /// Sleeps until `deadline`; false if the timer could not be used (the caller sleeps).
    pub fn sleep_until(&self, deadline: std::time::Instant) -> bool {
        use nix::sys::timerfd::{Expiration, TimerSetTimeFlags};
        use nix::time::{clock_gettime, ClockId};
        let Ok(now) = clock_gettime(ClockId::CLOCK_MONOTONIC) else {
            return false;
        };
        // The expiry is absolute: time spent between this reading and the call does not
        // stretch the sleep.
        let remaining = deadline.saturating_duration_since(std::time::Instant::now());
        let at = nix::sys::time::TimeSpec::from(std::time::Duration::from(now) + remaining);
        self.0
            .set(
                Expiration::OneShot(at),
                TimerSetTimeFlags::TFD_TIMER_ABSTIME,
            )
            .is_ok()
            && self.0.wait().is_ok()
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_time_grows_with_work() {
        let before = cpu_time();
        let mut x = 0u64;
        let start = std::time::Instant::now();
        while start.elapsed() < std::time::Duration::from_millis(50) {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
        assert!(cpu_time() > before, "{x}");
    }

    #[test]
    fn run_delay_is_read_and_never_goes_back() {
        let mut delay = RunDelay::of_this_thread();
        let first = delay.read();
        for _ in 0..200 {
            std::thread::yield_now();
        }
        assert!(delay.read() >= first);
        if std::path::Path::new("/proc/thread-self/schedstat").exists() {
            assert!(delay.file.is_some());
            // The test thread has run, so it has a schedstat line; a thread that never
            // waited reads 0, which is a valid reading too.
            assert!(delay.len > 0);
        }
    }
}
