//! One frame of a recording, as the writer takes it and the reader gives it back.

use marus_engine::{GrayImage, SegmentId};
use nalgebra::{Isometry3, Matrix4};

/// One B-mode frame with everything needed to redo its compounding offline (field names: [`names`](super::names)).
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedFrame {
    /// Acquisition time in the recorded run, s (`Timestamp`).
    pub time_s: f64,
    /// The B-mode image (MF orientation).
    pub image: GrayImage,
    /// `ImageToProbe`.
    pub probe_from_image: Matrix4<f64>,
    /// `ProbeToBase`, when the frame could be placed.
    pub base_from_probe: Option<Isometry3<f64>>,
    /// `ImageToReference`, with the segment correction applied; only a compounded frame's is read back.
    pub reference_from_image: Option<Matrix4<f64>>,
    /// `SegmentId`.
    pub segment: SegmentId,
    /// `Compounded`.
    pub compounded: bool,
    /// `SkipReason`: why it was not compounded.
    pub skip_reason: Option<SkipReason>,
    /// `ContactForceN`, N.
    pub contact_force_n: Option<f64>,
}

/// Why a frame was recorded but not compounded; stored by [`name`](Self::name).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SkipReason {
    /// Taken while not imaging (approach, retract, halted).
    NotSweeping,
    /// Taken after the estimated onset of an object motion (or a marker loss) and before the resume.
    ObjectMoving,
    /// No robot state close enough in time to place it.
    NoPose,
    /// Contact force outside the band.
    NoContact,
}

impl SkipReason {
    /// Every reason, in declaration order.
    pub const ALL: [Self; 4] = [
        Self::NotSweeping,
        Self::ObjectMoving,
        Self::NoPose,
        Self::NoContact,
    ];

    /// The name written to the recording (the sweep report's key is its `snake_case` form).
    pub fn name(self) -> &'static str {
        match self {
            Self::NotSweeping => "NotSweeping",
            Self::ObjectMoving => "ObjectMoving",
            Self::NoPose => "NoPose",
            Self::NoContact => "NoContact",
        }
    }

    /// The reason written as `name`, if there is one.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.name() == name)
    }
}

#[cfg(test)]
mod tests {
    use super::SkipReason;

    #[test]
    fn every_skip_reason_is_read_back_from_its_name() {
        for reason in SkipReason::ALL {
            assert_eq!(SkipReason::from_name(reason.name()), Some(reason));
        }
        assert_eq!(SkipReason::from_name("not_sweeping"), None);
    }
}
