//! The journal of a recording in progress, `recording.partial/`: `pixels.u8` (every frame's pixels, one
//! after the other) and `frames.jsonl` (one [`JournalEntry`] per frame). The writer appends to it; the
//! writer and recovery both turn its entries into sequence frames, so a recovered recording is the file
//! the writer would have finished, byte for byte.

use std::path::{Path, PathBuf};

use marus_engine::GrayImage;
use marus_engine::io::{NamedTransform, SequenceFrame, ToolStatus};
use nalgebra::Matrix4;
use serde::{Deserialize, Serialize};

use super::names::{
    COMPOUNDED, CONTACT_FORCE_N, IMAGE_TO_PROBE, IMAGE_TO_REFERENCE, PROBE_TO_BASE, SEGMENT_ID, SKIP_REASON,
};
use super::{RecordedFrame, SkipReason};

pub(super) const PIXELS_FILE: &str = "pixels.u8";
pub(super) const FRAMES_FILE: &str = "frames.jsonl";
/// The largest frame recovery accepts from a journal line, pixels (8192 x 8192).
pub(super) const MAX_FRAME_PIXELS: usize = 64 << 20;

/// Where the journal of the recording to be finished as `output` lives: `DIR/recording.igs.mha` ->
/// `DIR/recording.partial/`.
pub fn partial_dir_for(output: &Path) -> PathBuf {
    let name = output.file_name().and_then(|n| n.to_str()).unwrap_or("recording");
    let stem = name.split('.').next().unwrap_or(name);
    output.with_file_name(format!("{stem}.partial"))
}

/// One journal line: everything of a frame except its pixels, matrices row-major.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(super) struct JournalEntry {
    pub(super) width: u32,
    pub(super) height: u32,
    timestamp_s: f64,
    segment: u32,
    compounded: bool,
    skip_reason: Option<String>,
    contact_force_n: Option<f64>,
    reference_from_image: Option<[f64; 16]>,
    base_from_probe: Option<[f64; 16]>,
    probe_from_image: [f64; 16],
}

fn row_major(m: &Matrix4<f64>) -> [f64; 16] {
    let mut out = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            out[r * 4 + c] = m[(r, c)];
        }
    }
    out
}

impl JournalEntry {
    pub(super) fn of(frame: &RecordedFrame) -> Self {
        Self {
            width: frame.image.width(),
            height: frame.image.height(),
            timestamp_s: frame.time_s,
            segment: frame.segment,
            compounded: frame.compounded,
            skip_reason: frame.skip_reason.map(|r| r.name().to_string()),
            contact_force_n: frame.contact_force_n,
            reference_from_image: frame.reference_from_image.as_ref().map(row_major),
            base_from_probe: frame
                .base_from_probe
                .as_ref()
                .map(|p| row_major(&p.to_homogeneous())),
            probe_from_image: row_major(&frame.probe_from_image),
        }
    }

    /// What is wrong with an entry read back, if anything.
    pub(super) fn problem(&self) -> Option<String> {
        let pixels = self.width as usize * self.height as usize;
        if pixels == 0 || pixels > MAX_FRAME_PIXELS {
            return Some(format!("implausible frame size {}x{}", self.width, self.height));
        }
        match &self.skip_reason {
            Some(name) if SkipReason::from_name(name).is_none() => {
                Some(format!("unknown skip reason {name:?}"))
            }
            _ => None,
        }
    }

    /// The frame as the sequence stores it (the recording's fields, see [`names`](super::names)).
    pub(super) fn sequence_frame(&self, image: GrayImage) -> SequenceFrame {
        let transform = |name: &str, m: Matrix4<f64>, ok: bool| {
            NamedTransform::new(name, m, if ok { ToolStatus::Ok } else { ToolStatus::Invalid })
                .expect("the recording's transform names are valid PLUS names")
        };
        let reference = self
            .reference_from_image
            .as_ref()
            .map(|m| Matrix4::from_row_slice(m));
        let probe = self.base_from_probe.as_ref().map(|m| Matrix4::from_row_slice(m));
        let mut frame = SequenceFrame::new(Some(image), Some(self.timestamp_s))
            .with_transform(transform(
                IMAGE_TO_REFERENCE,
                reference.unwrap_or_else(Matrix4::identity),
                self.compounded && reference.is_some(),
            ))
            .with_transform(transform(
                PROBE_TO_BASE,
                probe.unwrap_or_else(Matrix4::identity),
                probe.is_some(),
            ))
            .with_transform(transform(
                IMAGE_TO_PROBE,
                Matrix4::from_row_slice(&self.probe_from_image),
                true,
            ))
            .with_field(SEGMENT_ID, &self.segment.to_string())
            .with_field(COMPOUNDED, if self.compounded { "1" } else { "0" });
        if let Some(reason) = &self.skip_reason {
            frame = frame.with_field(SKIP_REASON, reason);
        }
        if let Some(force) = self.contact_force_n {
            frame = frame.with_field(CONTACT_FORCE_N, &format!("{force:.3}"));
        }
        frame
    }
}
