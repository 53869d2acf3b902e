//! Passive markers: retro-reflective 11.5 mm spheres, bright in the infrared image.
//!
//! ```text
//!   IR (u16) --threshold, blobs--> sub-pixel centroids --size/shape checks--> ray through centroid
//!   depth ring around the blob --robust plane--> skin surface --offset by the radius--> centre in camera (mm)
//!   centres over time --gated assignment + rigid re-identification--> stable ids
//! ```
//!
//! - [`detect_markers`] finds blobs above a threshold relative to the scene's IR level, refines each at
//!   its own half-maximum, computes an intensity-weighted sub-pixel centroid, rejects blobs of the wrong
//!   shape (axis ratio, fill) and of the wrong size for their depth (the apparent radius of an 11.5 mm
//!   sphere is `f R / sqrt(d² - R²)`), and places the sphere's centre in 3D. The Kinect usually has no
//!   depth on a retro-reflector, so the centre comes from the skin around it: a robust plane through the
//!   depth ring around the blob, then the point on the centroid's ray one radius above that plane
//!   ([`CentreMethod::RingPlane`]). The simpler "median ring depth, back off one radius along the ray"
//!   ([`CentreMethod::RingMedian`]) is kept for comparison: it is biased when the skin is seen obliquely.
//! - [`MarkerTracker`] keeps ids: constant-velocity prediction, gating and an optimal assignment
//!   (Hungarian), and when the object jumped beyond the gate (a patient motion between two frames), a
//!   re-identification by the rigid configuration (inter-marker distances do not change under motion).

mod assign;
mod detect;
mod track;

pub use assign::assign_min_cost;
pub use detect::{detect_markers, ir_background_level};
pub use track::{MarkerTracker, Track, TrackerParams};

use nalgebra::Point2;
use nalgebra::Point3;
use serde::{Deserialize, Serialize};

/// How a sphere's centre is placed in 3D.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CentreMethod {
    /// Median depth of the ring around the blob, then one radius back towards the camera along the ray.
    RingMedian,
    /// Robust plane through the ring, then the point of the ray one radius above the plane.
    #[default]
    RingPlane,
}

/// Where a detection's 3D centre came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CentreSource {
    /// A plane through the skin around the marker.
    RingPlane,
    /// The median depth of the skin around the marker.
    RingMedian,
    /// A sphere of the known radius fitted to depth readings on the marker itself.
    SphereSurface,
}

/// Parameters of marker detection.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MarkerParams {
    /// Sphere radius, mm (11.5 mm spheres).
    pub sphere_radius_mm: f64,
    /// A pixel is a candidate when brighter than this multiple of the scene's median IR.
    pub threshold_over_background: f64,
    /// Blobs smaller than this (pixels at half maximum) are noise.
    pub min_area_px: usize,
    /// Blobs larger than this are not markers (and are not grown further).
    pub max_area_px: usize,
    /// Accepted ratio of measured to predicted apparent radius, `(lo, hi)`.
    pub radius_ratio_range: (f64, f64),
    /// Smallest minor/major axis ratio (1 = circle).
    pub min_axis_ratio: f64,
    /// Accepted area over the area of the moment ellipse (1 for a filled ellipse), `(lo, hi)`.
    pub fill_range: (f64, f64),
    /// Ring for the skin depth: inner radius = blob radius times this plus `ring_gap_px`.
    pub ring_inner_factor: f64,
    /// See `ring_inner_factor`, pixels (covers the Kinect's halo of missing depth).
    pub ring_gap_px: f64,
    /// Outer radius of the ring as a multiple of the blob radius (at least inner + 6 px).
    pub ring_outer_factor: f64,
    /// Fewest valid depth readings in the ring.
    pub min_ring_points: usize,
    /// How the centre is placed.
    pub centre_method: CentreMethod,
}

impl Default for MarkerParams {
    fn default() -> Self {
        Self {
            sphere_radius_mm: 5.75,
            threshold_over_background: 8.0,
            min_area_px: 6,
            max_area_px: 4000,
            radius_ratio_range: (0.6, 1.5),
            min_axis_ratio: 0.65,
            fill_range: (0.8, 1.25),
            ring_inner_factor: 1.15,
            ring_gap_px: 2.0,
            ring_outer_factor: 2.5,
            min_ring_points: 12,
            centre_method: CentreMethod::RingPlane,
        }
    }
}

/// One detected marker.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MarkerDetection {
    /// Sub-pixel centroid of the blob (the image of the sphere's centre), pixels.
    pub pixel: [f64; 2],
    /// Radius of the blob at half maximum, pixels.
    pub radius_px: f64,
    /// Radius expected for a sphere at that distance, pixels.
    pub expected_radius_px: f64,
    /// Minor/major axis ratio.
    pub axis_ratio: f64,
    /// Peak IR.
    pub peak_ir: u16,
    /// Centre of the sphere, camera frame, mm.
    pub centre_camera_mm: [f64; 3],
    /// Where the centre's depth came from.
    pub centre_source: CentreSource,
}

impl MarkerDetection {
    /// The centroid as a point.
    pub fn pixel_point(&self) -> Point2<f64> {
        Point2::new(self.pixel[0], self.pixel[1])
    }

    /// The centre as a point.
    pub fn centre(&self) -> Point3<f64> {
        Point3::from(self.centre_camera_mm)
    }
}

/// Why a bright blob is not a marker.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "reason")]
pub enum RejectReason {
    /// Fewer pixels than `min_area_px`.
    TooFewPixels {
        /// Pixels at half maximum.
        area_px: usize,
    },
    /// More pixels than `max_area_px`.
    TooManyPixels,
    /// Elongated or ragged.
    NotRound {
        /// Minor/major axis ratio.
        axis_ratio: f64,
        /// Area over moment-ellipse area.
        fill: f64,
    },
    /// No usable depth around it, so neither a centre nor a size check.
    NoDepth,
    /// Apparent radius inconsistent with an 11.5 mm sphere at its distance.
    WrongSize {
        /// Measured radius, pixels.
        radius_px: f64,
        /// Expected radius, pixels.
        expected_radius_px: f64,
    },
}

/// A bright blob that was not accepted.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RejectedBlob {
    /// Centroid, pixels.
    pub pixel: [f64; 2],
    /// Why.
    pub reason: RejectReason,
}

/// What one IR frame held.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MarkerFrame {
    /// Accepted markers, in image scan order of their blobs.
    pub markers: Vec<MarkerDetection>,
    /// Bright blobs that are not markers.
    pub rejected: Vec<RejectedBlob>,
    /// Median IR of the frame.
    pub background_ir: f64,
    /// Candidate threshold used.
    pub threshold_ir: f64,
}
