//! marus: motion-aware robotic 3D ultrasound. This crate holds the sweep controller ([`controller`]) and
//! the sweep report ([`report`]); the `marus` binary (`src/main.rs`) is its command-line interface.

pub mod controller;
pub mod report;
