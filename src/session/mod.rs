//! Complete sweeps with concrete devices: the digital twin ([`twin`]), the paper's experiments run on it
//! ([`experiment`]), any configured mix of replayed and real devices ([`system`], `SYSTEM.toml`), and what
//! they share ([`common`]: the run with the replay loggers, the output files). Only this layer (and the CLI
//! on top of it) picks devices; the controller below it knows only the role traits.

pub mod common;
pub mod experiment;
pub mod system;
pub mod twin;
