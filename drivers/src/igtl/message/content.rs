//! The fixed-layout contents besides IMAGE and TRANSFORM: POSITION, STATUS, STRING and the tools of a
//! TDATA message.

use nalgebra::Matrix4;

use crate::igtl::header::{self, ENCODING_US_ASCII};

/// POSITION content.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionContent {
    /// Position, mm.
    pub position_mm: [f32; 3],
    /// Orientation quaternion (x, y, z, w).
    pub quaternion: [f32; 4],
}

/// STATUS content.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StatusContent {
    /// Status code (1 = OK, 2 = unknown error, ... 19 = shutting down).
    pub code: u16,
    /// Device-specific sub-code.
    pub subcode: i64,
    /// Short error name (at most 20 bytes).
    pub error_name: String,
    /// Free text.
    pub message: String,
}

/// STRING content.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StringContent {
    /// IANA `MIBenum` (3 = US-ASCII, 106 = UTF-8).
    pub encoding: u16,
    /// The text.
    pub text: String,
}

impl StringContent {
    /// US-ASCII when possible, else UTF-8.
    pub fn new(text: &str) -> Self {
        Self {
            encoding: if text.is_ascii() {
                ENCODING_US_ASCII
            } else {
                header::ENCODING_UTF8
            },
            text: text.to_owned(),
        }
    }
}

/// Kinds of TDATA elements.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TrackingKind {
    /// 1: the tracker itself.
    Tracker,
    /// 2: a 6-DOF instrument.
    SixDof,
    /// 3: a 3-DOF (tip only) instrument.
    ThreeDof,
    /// 4: a 5-DOF (tip and axis) instrument.
    FiveDof,
}

impl TrackingKind {
    pub(super) fn code(self) -> u8 {
        match self {
            TrackingKind::Tracker => 1,
            TrackingKind::SixDof => 2,
            TrackingKind::ThreeDof => 3,
            TrackingKind::FiveDof => 4,
        }
    }

    pub(super) fn from_code(code: u8) -> Option<Self> {
        Some(match code {
            1 => TrackingKind::Tracker,
            2 => TrackingKind::SixDof,
            3 => TrackingKind::ThreeDof,
            4 => TrackingKind::FiveDof,
            _ => return None,
        })
    }
}

/// One tool of a TDATA message.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackingElement {
    /// Tool name (at most 20 bytes).
    pub name: String,
    /// Tool kind.
    pub kind: TrackingKind,
    /// The tool's pose (affine, last row 0 0 0 1), mm.
    pub matrix: Matrix4<f64>,
}
