//! The WGSL sources of the compounding engine, one kernel per file, embedded at compile time.
//!
//! Each kernel `shaders/<name>.wgsl` has a CPU mirror `engine/src/cpu/<name>.rs` and a pipeline labelled
//! `"<name>"`; the two are written in the same shape so they can be compared line by line.
