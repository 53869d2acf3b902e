//! marus: motion-aware robotic 3D ultrasound. This crate holds the sweep controller ([`controller`], a pure
//! state machine), the loop that runs it on devices with the live volume and the recording
//! ([`runner`]), the operator's stop on SIGINT/SIGTERM ([`interrupt`]), the sweep report ([`report`]),
//! complete sweeps on concrete devices ([`session`]), the paper's experiments on the digital twin
//! ([`experiment`]) and the checked JSON inputs of `plan`, `register` and `calibrate` ([`inputs`]); the
//! `marus` binary (`src/main.rs`) is its command-line interface.

pub mod controller;
pub mod experiment;
pub mod inputs;
pub mod interrupt;
pub mod live;
pub mod report;
pub mod runner;
pub mod session;
pub mod vessel;
