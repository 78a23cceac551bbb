//! Replay: recorded (v, ω) streams re-fed to any estimator variant offline. Not written yet.
