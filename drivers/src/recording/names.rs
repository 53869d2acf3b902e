//! The per-frame names of `recording.igs.mha`, for its writer, its reader and anyone building a
//! recording by hand. Transforms are PLUS names (`AToB` = marus `b_from_a`), stored as
//! `Seq_FrameNNNN_<name>Transform` and `..._<name>TransformStatus`; fields as `Seq_FrameNNNN_<name>`.
//! Besides these, every frame has PLUS's `Timestamp` and `ImageStatus`.

/// `reference_from_image` with the segment correction applied (the object frame at the start of the
/// sweep); status OK only for a compounded frame, and read back only then.
pub const IMAGE_TO_REFERENCE: &str = "ImageToReference";
/// The raw robot pose `base_from_probe` at the frame's time; status OK when the frame could be placed.
pub const PROBE_TO_BASE: &str = "ProbeToBase";
/// The probe calibration `probe_from_image` (always OK; the reader requires it).
pub const IMAGE_TO_PROBE: &str = "ImageToProbe";
/// The sweep segment, a decimal number (0 when absent).
pub const SEGMENT_ID: &str = "SegmentId";
/// Whether the frame was compounded: `0` or `1` (0 when absent).
pub const COMPOUNDED: &str = "Compounded";
/// Why it was not compounded: a [`SkipReason`](super::SkipReason) name; absent for compounded frames.
pub const SKIP_REASON: &str = "SkipReason";
/// The measured contact force, N, with three decimals; absent when unknown.
pub const CONTACT_FORCE_N: &str = "ContactForceN";
