//! The MCAP flight recorder (SPEC §11): every channel, written as `ros2msg` schema + `cdr`
//! message from the samples' raw bytes. Not written yet.
