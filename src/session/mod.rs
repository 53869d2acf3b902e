//! Complete sweeps with concrete devices: the digital twin ([`twin`]), any configured mix of replayed and
//! real devices ([`system`], `SYSTEM.toml`), and what they share ([`common`]: the run with the replay
//! loggers, the output files), and the recovery of a folder a dead run left ([`recovery`]). Only this layer (and the CLI on top of it) picks devices; the controller
//! below it knows only the role traits. The paper's experiments on the twin are [`crate::experiment`].

pub mod common;
pub mod recovery;
pub mod system;
pub mod twin;
