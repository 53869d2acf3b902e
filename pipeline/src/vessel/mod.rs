//! Vessel lumen segmentation in B-mode frames: per frame, the vessel's dark (anechoic) lumen as a
//! mask with a centroid and a confidence, classical image processing with no learned model, fast
//! enough to run on every frame of a 50 fps stream.
//!
//! ```text
//!   image (column c lateral, row r depth; pixel_mm = (column, row) spacing)
//!     --signal mask--> pixels between the first and last lit pixel of each column
//!                      (uncoupled columns and the black below the block have no signal)
//!     --box blur over the signal pixels (smoothing_radius_mm)--> speckle-free tissue level
//!     --smoothed < dark_fraction * median tissue level--> dark pixels
//!     --4-connected components--> candidates, rejected when open (touching the border or the
//!                      no-signal area), too small or too large for lumen_radius_mm, or not compact
//!     --edge refined on the unsmoothed frame, holes filled--> candidate lumens
//!     --score = contrast * shape * consistency with the previous frames' lumen--> the best one
//! ```
//!
//! Temporal consistency: a vessel moves little between frames (at 50 fps and 10 mm/s the image plane
//! moves 0.2 mm), so a candidate far from the previous lumen, or of a very different area, scores
//! lower ([`SegmenterParams::jump_scale_mm`], [`SegmenterParams::area_change_scale`]); among two dark
//! discs the one near the previous lumen wins, and a lumen that jumps is reported with a lower
//! confidence. [`LumenSegmenter::reset`] forgets the previous lumen (a new segment of the sweep).
//!
//! The twin's frames (`marus_drivers::sim::ultrasound`) are measured against their true lumen in
//! `drivers/tests/sim_ultrasound.rs`; `pipeline/benches/vision.rs` times a frame.
//!
//! With the feature `onnx`, `OnnxSegmenter` (module `onnx`) segments with a learned model (a
//! U-Net in an ONNX file) instead; [`FrameSegmenter`] holds either, so a caller picks one at start-up
//! and segments every frame the same way.

#[cfg(feature = "onnx")]
pub mod onnx;
mod regions;
mod segment;
mod smoothing;

use std::ops::RangeInclusive;

use serde::{Deserialize, Serialize};

#[cfg(feature = "onnx")]
pub use onnx::{OnnxSegmenter, OnnxSpec, OutputKind, metadata_keys};
pub use segment::LumenSegmenter;

/// Parameters of the lumen segmentation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegmenterParams {
    /// Radius range of a lumen, mm (default 1.0..=6.0): a dark region whose equivalent radius
    /// `sqrt(area / pi)` lies outside is not a lumen.
    pub lumen_radius_mm: RangeInclusive<f64>,
    /// Half width of the box blur that averages the speckle out, mm (default 0.5: a 5 x 5 box at the
    /// twin's 0.25 mm pixels, about three speckle grains across).
    pub smoothing_radius_mm: f64,
    /// A smoothed pixel darker than this fraction of the frame's tissue level (the median smoothed
    /// grey level of the pixels with signal) is dark; the refined edge uses the same level on the
    /// unsmoothed frame (default 0.35, unitless, in (0, 1)).
    pub dark_fraction: f64,
    /// Grey level at or below which pixels at the top and bottom of a column carry no signal (the
    /// probe does not couple there, or the block has ended) (default 0).
    pub no_signal_level: u8,
    /// Smallest minor-to-major axis ratio of a lumen's moment ellipse (default 0.4, unitless: a vessel
    /// cut at 66 degrees from its axis still passes, an elongated shadow does not).
    pub min_axis_ratio: f64,
    /// Smallest ratio of a lumen's area to the area of its moment ellipse (default 0.8, unitless: a disc
    /// gives about 1, a crescent or a dark region with branches much less).
    pub min_ellipse_fill: f64,
    /// Distance of a candidate's centroid from the previous lumen's at which its consistency halves,
    /// mm (default 2.0).
    pub jump_scale_mm: f64,
    /// `|ln(area / previous area)|` at which a candidate's consistency halves (default 0.3, unitless: an
    /// area 35 % larger or 26 % smaller than the previous lumen's).
    pub area_change_scale: f64,
    /// Frames without a lumen after which the previous lumen is forgotten, frames (default 25: half a
    /// second at 50 fps).
    pub forget_after_frames: u32,
}

impl Default for SegmenterParams {
    fn default() -> Self {
        Self {
            lumen_radius_mm: 1.0..=6.0,
            smoothing_radius_mm: 0.5,
            dark_fraction: 0.35,
            no_signal_level: 0,
            min_axis_ratio: 0.4,
            min_ellipse_fill: 0.8,
            jump_scale_mm: 2.0,
            area_change_scale: 0.3,
            forget_after_frames: 25,
        }
    }
}

/// Why a segmenter could not be built, or a learned one could not segment a frame.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SegmentError {
    /// A parameter is out of its range.
    #[error("segmenter parameter `{field}`: {problem}")]
    InvalidParameter {
        /// The field of [`SegmenterParams`] (or of the learned segmenter's `OnnxSpec`).
        field: &'static str,
        /// What is wrong with its value.
        problem: String,
    },
    /// The pixel size is not finite and positive.
    #[error("pixel size must be finite and positive in both directions, got {0:?} mm")]
    InvalidPixelSize([f64; 2]),
    /// The model file could not be read.
    #[error("cannot read the segmentation model {path}: {problem}")]
    ModelRead {
        /// The file.
        path: String,
        /// The I/O error.
        problem: String,
    },
    /// The file is not an ONNX model, or tract cannot load or plan its graph (an unsupported
    /// operator, shapes that do not fit).
    #[error("segmentation model {path}: {problem}")]
    ModelParse {
        /// The file.
        path: String,
        /// What failed.
        problem: String,
    },
    /// The model is ONNX but breaks the segmenter's contract: its input is not `[1, 1, H, W]` f32,
    /// its output not one `[1, 1, H, W]` map, or its `marus.*` metadata is not understood.
    #[error("segmentation model {path} does not fit the segmenter: {problem}")]
    ModelContract {
        /// The file.
        path: String,
        /// Which part of the contract, and what the model has instead.
        problem: String,
    },
    /// Running the model on a frame failed inside the inference engine.
    #[error("segmentation model inference failed: {0}")]
    Inference(String),
    /// The model ran but its output cannot be a lumen map (wrong shape, not finite, a probability
    /// outside [0, 1]).
    #[error("segmentation model output: {0}")]
    ModelOutput(String),
}

/// Either segmenter behind one interface: the classical one ([`LumenSegmenter`]) or, with the
/// feature `onnx`, the learned one (`OnnxSegmenter`).
// One segmenter lives for a whole sweep: a few hundred bytes more in the smaller variant cost
// nothing, and a box would only add an indirection per frame.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum FrameSegmenter {
    /// Classical image processing, with memory of the previous frames' lumen.
    Classical(LumenSegmenter),
    /// A learned model in an ONNX file.
    #[cfg(feature = "onnx")]
    Onnx(OnnxSegmenter),
}

impl FrameSegmenter {
    /// The lumen in `image`. The classical segmenter never fails; the learned one fails when its
    /// model cannot run on the frame or gives an output that is not a lumen map.
    pub fn segment(&mut self, image: &marus_engine::GrayImage) -> Result<LumenSegmentation, SegmentError> {
        match self {
            Self::Classical(segmenter) => Ok(segmenter.segment(image)),
            #[cfg(feature = "onnx")]
            Self::Onnx(segmenter) => segmenter.segment(image),
        }
    }

    /// Forgets what the previous frames left (a new segment of the sweep starts).
    pub fn reset(&mut self) {
        match self {
            Self::Classical(segmenter) => segmenter.reset(),
            #[cfg(feature = "onnx")]
            Self::Onnx(segmenter) => segmenter.reset(),
        }
    }
}

impl From<LumenSegmenter> for FrameSegmenter {
    fn from(segmenter: LumenSegmenter) -> Self {
        Self::Classical(segmenter)
    }
}

#[cfg(feature = "onnx")]
impl From<OnnxSegmenter> for FrameSegmenter {
    fn from(segmenter: OnnxSegmenter) -> Self {
        Self::Onnx(segmenter)
    }
}

/// The lumen found in one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct LumenSegmentation {
    /// Same size as the frame: 255 = lumen, 0 = not.
    pub mask: marus_engine::GrayImage,
    /// How sure the segmenter is, 0..=1 (contrast x shape x consistency with the previous frames); 0
    /// when nothing was found.
    pub confidence: f64,
    /// Centroid (column, row) of the lumen, pixels; `None` when nothing was found.
    pub centroid_px: Option<[f64; 2]>,
    /// Pixels of the lumen.
    pub area_px: usize,
}

impl SegmenterParams {
    /// Checks every field, naming the first one out of range.
    pub fn validate(&self) -> Result<(), SegmentError> {
        let invalid =
            |field: &'static str, problem: String| Err(SegmentError::InvalidParameter { field, problem });
        let (low, high) = (*self.lumen_radius_mm.start(), *self.lumen_radius_mm.end());
        if !(low.is_finite() && high.is_finite() && low > 0.0 && high >= low) {
            return invalid(
                "lumen_radius_mm",
                format!("must be finite, positive and ordered, got {low}..={high} mm"),
            );
        }
        if !(self.smoothing_radius_mm.is_finite() && self.smoothing_radius_mm >= 0.0) {
            return invalid(
                "smoothing_radius_mm",
                format!(
                    "must be finite and not negative, got {} mm",
                    self.smoothing_radius_mm
                ),
            );
        }
        if !(self.dark_fraction > 0.0 && self.dark_fraction < 1.0) {
            return invalid(
                "dark_fraction",
                format!("must lie in (0, 1), got {}", self.dark_fraction),
            );
        }
        if !(0.0..=1.0).contains(&self.min_axis_ratio) {
            return invalid(
                "min_axis_ratio",
                format!("must lie in [0, 1], got {}", self.min_axis_ratio),
            );
        }
        if !(0.0..=1.0).contains(&self.min_ellipse_fill) {
            return invalid(
                "min_ellipse_fill",
                format!("must lie in [0, 1], got {}", self.min_ellipse_fill),
            );
        }
        if !(self.jump_scale_mm.is_finite() && self.jump_scale_mm > 0.0) {
            return invalid(
                "jump_scale_mm",
                format!("must be finite and positive, got {} mm", self.jump_scale_mm),
            );
        }
        if !(self.area_change_scale.is_finite() && self.area_change_scale > 0.0) {
            return invalid(
                "area_change_scale",
                format!("must be finite and positive, got {}", self.area_change_scale),
            );
        }
        Ok(())
    }
}
