//! What a run is, shared by the command line, the service processes, the recorder's manifest
//! and replay: the run's arguments ([`RunSpec`]), the pacing [`Mode`], the [`Scheduling`] settings, and the [`Manifest`]
//! kept in every recording. No IPC here: replay reads recordings without linking iceoryx2.

pub mod live;
pub mod manifest;
pub mod scheduling;
pub mod spec;

pub use live::{LiveAddress, LiveReport, DEFAULT_LIVE_ADDRESS, DEFAULT_LIVE_RATE_HZ};
pub use manifest::{sha256_hex, Manifest, ManifestError, MANIFEST_VERSION};
pub use scheduling::{Affinity, Priorities, Scheduling, TickWait};
pub use spec::{ControllerArg, Mode, Overrun, RunSpec, Switch, DEFAULT_ESTIMATOR};
