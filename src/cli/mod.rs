//! The subcommands of `marus`, one module each.

pub mod calibrate;
pub mod compound;
pub mod experiment;
pub mod live;
pub mod plan;
pub mod recover;
pub mod register;
pub mod study;
pub mod sweep;
