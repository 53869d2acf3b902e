//! The motion-aware sweep controller (paper Sec. II-A, II-E): plans the sweep from what the camera sees,
//! drives the robot along it under force control, watches the markers, stops on object motion,
//! re-registers, resumes from the breakpoint and stitches the parts into one volume (step-wise compounding).
//!
//! - [`machine`]: the pure, clock-driven state machine (`step(event, now) -> commands`);
//! - [`path`]: the planned probe poses as a path in the robot base frame;
//! - [`pose_history`]: robot poses over time, to place each B-mode frame at its acquisition time;
//! - [`config`]: speeds, forces, timeouts and the safety envelope.
//!
//! Everything here is pure: no device, file or clock. The loop that runs it on devices, with the live
//! volume and the recording, is [`crate::runner`].

pub mod config;
pub mod machine;
pub mod path;
pub mod pose_history;

pub use config::ControllerConfig;
pub use machine::{Command, Event, Phase, SweepController, SweepLog};
