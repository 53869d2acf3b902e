//! marus: motion-aware robotic 3D ultrasound. This crate holds the sweep controller ([`controller`]), the
//! sweep report ([`report`]) and complete sweeps on concrete devices ([`session`]); the `marus` binary
//! (`src/main.rs`) is its command-line interface.

pub mod controller;
pub mod report;
pub mod session;
