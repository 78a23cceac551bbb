//! How the stack's processes wait and where they run (docs/timing.md#scheduling-and-placement):
//! the settings of the scheduling study as typed flags of `slipstream run`. They travel to every
//! process as arguments and into the recording's manifest, so a run made under a setting says
//! so. The defaults are what the study settled on (BENCHMARKS.md, "Scheduling").

use serde::{Deserialize, Serialize};
use slipstream_schemas::Role;
use std::collections::BTreeMap;

/// How the realtime plant waits for the start of its next tick.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TickWait {
    /// `clock_nanosleep` to the tick's start.
    #[default]
    Sleep,
    /// A timerfd armed for the tick's start (absolute time on the monotonic clock).
    Timerfd,
}

impl TickWait {
    pub fn name(self) -> &'static str {
        match self {
            Self::Sleep => "sleep",
            Self::Timerfd => "timerfd",
        }
    }
}

/// The processes of the loop, which run at SCHED_FIFO in realtime.
pub const LOOP_ROLES: [Role; 3] = [Role::Plant, Role::Estimator, Role::Controller];
/// What `--affinity` calls the observers (the launcher's observer thread, the recorder, the live
/// bridge), which it places beside the loop roles.
pub const OBSERVERS: &str = "observers";

/// The names `--fifo` accepts.
fn fifo_roles() -> Vec<&'static str> {
    LOOP_ROLES.iter().map(|r| r.name()).collect()
}

/// The names `--affinity` accepts.
fn placed_roles() -> Vec<&'static str> {
    let mut roles = fifo_roles();
    roles.push(OBSERVERS);
    roles
}

/// `ROLE=VALUE,ROLE=VALUE…` with each role named once, from `roles`.
fn parse_roles<T>(
    text: &str,
    roles: &[&str],
    value: impl Fn(&str) -> Result<T, String>,
) -> Result<BTreeMap<String, T>, String> {
    let mut map = BTreeMap::new();
    for entry in text.split(',').map(str::trim).filter(|e| !e.is_empty()) {
        let (role, v) = entry
            .split_once('=')
            .ok_or_else(|| format!("`{entry}`: expected ROLE=VALUE"))?;
        if !roles.contains(&role) {
            return Err(format!(
                "`{role}` is not a role here; expected one of {}",
                roles.join(", ")
            ));
        }
        let v = value(v).map_err(|e| format!("`{entry}`: {e}"))?;
        if map.insert(role.to_owned(), v).is_some() {
            return Err(format!("`{role}` is named twice"));
        }
    }
    if map.is_empty() {
        return Err("no ROLE=VALUE given".to_owned());
    }
    Ok(map)
}

/// SCHED_FIFO priorities per loop role (`plant=50,estimator=51,controller=52`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Priorities(pub BTreeMap<String, i32>);

impl std::str::FromStr for Priorities {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        parse_roles(text, &fifo_roles(), |v| match v.parse::<i32>() {
            Ok(p) if (1..=99).contains(&p) => Ok(p),
            _ => Err(format!("`{v}` is not a SCHED_FIFO priority (1 to 99)")),
        })
        .map(Self)
    }
}

impl std::fmt::Display for Priorities {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let entries: Vec<String> = self.0.iter().map(|(r, p)| format!("{r}={p}")).collect();
        f.write_str(&entries.join(","))
    }
}

/// Cores per role, `+` between cores (`plant=1,estimator=1,controller=1,observers=0`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Affinity(pub BTreeMap<String, Vec<usize>>);

impl std::str::FromStr for Affinity {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        parse_roles(text, &placed_roles(), |v| {
            v.split('+')
                .map(|c| {
                    c.parse::<usize>()
                        .map_err(|_| format!("`{c}` is not a core number"))
                })
                .collect()
        })
        .map(Self)
    }
}

impl std::fmt::Display for Affinity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let entries: Vec<String> = self
            .0
            .iter()
            .map(|(r, cores)| {
                let cores: Vec<String> = cores.iter().map(usize::to_string).collect();
                format!("{r}={}", cores.join("+"))
            })
            .collect();
        f.write_str(&entries.join(","))
    }
}

/// The scheduling settings of a run.
#[derive(Debug, Clone, Default, PartialEq, Eq, clap::Args, Serialize, Deserialize)]
pub struct Scheduling {
    /// Spin this long [µs] on a wake-up before blocking (default: 100 in lockstep, 0 in
    /// realtime, where the loop shares one core at SCHED_FIFO).
    #[arg(long, value_name = "US")]
    pub spin_us: Option<u64>,
    /// Realtime SCHED_FIFO priority per loop role (default: plant=50,estimator=51,controller=52,
    /// each a step above the process that wakes it).
    #[arg(long, value_name = "ROLE=PRIORITY,…")]
    pub fifo: Option<Priorities>,
    /// How the realtime plant waits for its next tick.
    #[arg(long, value_enum, default_value_t)]
    pub tick_wait: TickWait,
    /// Pin roles (plant, estimator, controller, observers) to cores, `+` between cores, instead
    /// of the default placement (realtime: the loop on the last core, the observers on the
    /// others; lockstep: left to the kernel).
    #[arg(long, value_name = "ROLE=CORE+CORE,…")]
    pub affinity: Option<Affinity>,
}

impl Scheduling {
    /// The SCHED_FIFO priority of a loop role.
    pub fn fifo_priority(&self, role: Role) -> i32 {
        if let Some(p) = self.fifo.as_ref().and_then(|f| f.0.get(role.name())) {
            return *p;
        }
        match role {
            Role::Plant => 50,
            Role::Estimator => 51,
            _ => 52,
        }
    }

    /// The cores `--affinity` names for a loop role, if it names any.
    pub fn cores(&self, role: Role) -> Option<&[usize]> {
        self.placed(role.name())
    }

    /// The cores `--affinity` names for the observers, if it names any.
    pub fn observer_cores(&self) -> Option<&[usize]> {
        self.placed(OBSERVERS)
    }

    fn placed(&self, name: &str) -> Option<&[usize]> {
        self.affinity
            .as_ref()
            .and_then(|a| a.0.get(name))
            .map(Vec::as_slice)
    }

    /// The same settings as arguments for a process (nothing for the defaults).
    pub fn to_args(&self) -> Vec<String> {
        let mut args = Vec::new();
        if let Some(us) = self.spin_us {
            args.extend(["--spin-us".to_owned(), us.to_string()]);
        }
        if let Some(fifo) = &self.fifo {
            args.extend(["--fifo".to_owned(), fifo.to_string()]);
        }
        if self.tick_wait != TickWait::default() {
            args.extend(["--tick-wait".to_owned(), self.tick_wait.name().to_owned()]);
        }
        if let Some(affinity) = &self.affinity {
            args.extend(["--affinity".to_owned(), affinity.to_string()]);
        }
        args
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        scheduling: Scheduling,
    }

    fn parse(args: &[&str]) -> Result<Scheduling, String> {
        Cli::try_parse_from(std::iter::once("run").chain(args.iter().copied()))
            .map(|c| c.scheduling)
            .map_err(|e| e.to_string())
    }

    #[test]
    fn settings_round_trip_through_arguments() {
        let s = parse(&[
            "--spin-us",
            "20",
            "--fifo",
            "plant=50,estimator=50,controller=50",
            "--tick-wait",
            "timerfd",
            "--affinity",
            "plant=1,estimator=1,controller=1,observers=0+1",
        ])
        .unwrap();
        assert_eq!(s.fifo_priority(Role::Estimator), 50);
        assert_eq!(s.observer_cores(), Some(&[0, 1][..]));
        let args = s.to_args();
        let back = parse(&args.iter().map(String::as_str).collect::<Vec<_>>()).unwrap();
        assert_eq!(back, s);
        assert!(Scheduling::default().to_args().is_empty());
        assert_eq!(Scheduling::default().fifo_priority(Role::Controller), 52);
    }

    #[test]
    fn a_bad_setting_is_named() {
        let e = parse(&["--fifo", "recorder=50"]).unwrap_err();
        assert!(e.contains("recorder") && e.contains("plant"), "{e}");
        let e = parse(&["--fifo", "plant=120"]).unwrap_err();
        assert!(e.contains("120") && e.contains("1 to 99"), "{e}");
        let e = parse(&["--affinity", "plant=one"]).unwrap_err();
        assert!(e.contains("`one` is not a core number"), "{e}");
        let e = parse(&["--affinity", "plant=0,plant=1"]).unwrap_err();
        assert!(e.contains("named twice"), "{e}");
    }
}
