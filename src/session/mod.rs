//! Complete sweeps with concrete devices: the digital twin ([`twin`]), and the paper's experiments run on it
//! ([`experiment`]). Only this layer (and the CLI on top of it) picks devices; the controller below it knows
//! only the role traits.

pub mod experiment;
pub mod twin;
