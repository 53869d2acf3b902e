//! The vision half of the sweep planning, stages 1-4 on one RGB-D + IR frame: markers, which two end
//! the line, the line's 2D centre line, its 3D trajectory and the surface normals along it.
//!
//! ```text
//!   IR + depth --markers::detect_markers--> marker centres (camera, mm)
//!   RGB + marker pixels --line::line_evidence over marker pairs--> end markers (start, end)
//!   RGB --line::extract_line--> 2D centre line (visible pieces), visible fraction
//!   depth --depth::DepthView::lift--> 3D trajectory (camera, mm), resampled every `trajectory_step_mm`
//!   depth --normals::estimate_normals--> outward normals (probe Z = -normal)
//! ```
//!
//! The result feeds `planning::plan_sweep` (key points, orientations, poses).
//!
//! Paper first, then better where it is weak: each improvement is a parameter choice with the paper's
//! form kept (`ExtractionMethod`, `LiftMethod`, `NormalMethod`, `CentreMethod`), and
//! `pipeline/tests/vision_stages.rs` measures both on random renders. The paper has two markers; with
//! more, the end markers are the pair whose extracted line ends near both ([`choose_end_markers`]).
//! After the lift, depth outliers along the path are cut and the 3D line is smoothed by a moving
//! average ([`TrajectoryParams`]: 4 mm) and resampled every 1 mm.

use nalgebra::{Point2, Point3, Unit, Vector3};
use serde::{Deserialize, Serialize};

use crate::camera::CameraIntrinsics;
use crate::depth::{DepthView, LiftParams};
use crate::images::RgbdFrame;
use crate::line::{self, ChromaPlanes, ExtractedLine, LineEnds, LineError, LineParams, polyline};
use crate::markers::{MarkerDetection, MarkerFrame, MarkerParams, detect_markers};
use crate::normals::{NormalParams, estimate_normals, fill_normal_gaps};

/// Parameters of all vision stages.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct VisionParams {
    /// Marker detection.
    pub markers: MarkerParams,
    /// Line extraction.
    pub line: LineParams,
    /// 2D -> 3D lift.
    pub lift: LiftParams,
    /// Normals.
    pub normals: NormalParams,
    /// Trajectory sampling.
    pub trajectory: TrajectoryParams,
}

/// How the 3D trajectory is sampled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryParams {
    /// Spacing of the trajectory points, mm.
    pub step_mm: f64,
    /// Length of the moving average along the 3D line (0: none), mm.
    pub smoothing_mm: f64,
}

impl Default for TrajectoryParams {
    fn default() -> Self {
        Self {
            step_mm: 1.0,
            smoothing_mm: 4.0,
        }
    }
}

/// Why a frame gives no sweep path.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    /// Fewer than two markers.
    #[error(
        "found {found} marker(s) in the infrared image, need at least two at the line's ends ({rejected} bright blob(s) rejected: {reasons})"
    )]
    TooFewMarkers {
        /// Accepted markers.
        found: usize,
        /// Rejected blobs.
        rejected: usize,
        /// Their reasons.
        reasons: String,
    },
    /// No pair of markers has a line between them.
    #[error("no drawn line joins any pair of the {markers} markers")]
    NoMarkerPair {
        /// Markers found.
        markers: usize,
    },
    /// The line extraction failed for the chosen pair.
    #[error("line extraction between markers {start} and {end} failed: {source}")]
    Line {
        /// Start marker index.
        start: usize,
        /// End marker index.
        end: usize,
        /// Why.
        source: LineError,
    },
    /// The line has no depth readings under it.
    #[error("the line was found in the colour image but the depth image has no readings under it")]
    NoDepthOnLine,
}

/// The sweep path of one frame.
#[derive(Debug, Clone)]
pub struct DetectedPath {
    /// Markers and rejected blobs.
    pub markers: MarkerFrame,
    /// Indices into `markers.markers` of the start and end markers.
    pub end_markers: [usize; 2],
    /// The 2D line.
    pub line: ExtractedLine,
    /// The 3D trajectory, camera frame, mm: visible points, ordered start -> end, every `step_mm`.
    pub trajectory_camera_mm: Vec<Point3<f64>>,
    /// Index in `trajectory_camera_mm` where each visible piece starts.
    pub piece_starts: Vec<usize>,
    /// Outward surface normal at each trajectory point (probe Z is its opposite).
    pub normals_camera: Vec<Unit<Vector3<f64>>>,
    /// Trajectory points whose normal was filled in from a neighbour.
    pub normals_filled: usize,
    /// Trajectory points whose normal disagreed with its neighbours and was replaced (robust method).
    pub normals_replaced: usize,
    /// 2D centre-line samples that had no usable depth.
    pub lift_failures: usize,
    /// Wall time of each stage.
    pub timings: StageTimings,
}

/// Wall time of each stage of [`extract_sweep_path`], milliseconds (diagnostics only).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StageTimings {
    /// Marker detection.
    pub markers_ms: f64,
    /// Choosing the end markers.
    pub end_markers_ms: f64,
    /// Line extraction.
    pub line_ms: f64,
    /// 3D lift.
    pub lift_ms: f64,
    /// Normals.
    pub normals_ms: f64,
}

/// The pair of markers that a line joins. Every pair whose segment has at least two seeds on a
/// stroke is extracted (tracking method); a pair is consistent when the line ends near both of its
/// markers (within the end-gap allowance), since a line is drawn from one end marker to the other
/// and a marker elsewhere on the skin sits away from it. The longest consistent line wins; with
/// none consistent (an end hidden by the probe), the pair with the least excess end gap, then the
/// longest. The start is the marker further left in the image (then higher).
pub fn choose_end_markers(
    planes: &ChromaPlanes,
    markers: &MarkerFrame,
    params: &VisionParams,
) -> Option<[usize; 2]> {
    let found = &markers.markers;
    let tracking = LineParams {
        method: line::ExtractionMethod::Tracking,
        ..params.line
    };
    // (consistent, -excess gap, visible length, pair)
    let mut best: Option<(bool, f64, f64, [usize; 2])> = None;
    for i in 0..found.len() {
        for j in i + 1..found.len() {
            let ends = line_ends(markers, [i, j], params);
            if line::line_evidence(planes, &ends, &tracking) < 2 {
                continue;
            }
            let Ok(extracted) = line::extract_line_in(planes, &ends, &tracking) else {
                continue;
            };
            let excess: f64 = extracted
                .end_gaps_px
                .iter()
                .map(|g| (g - extracted.end_allowance_px).max(0.0))
                .sum();
            let length: f64 = extracted.piece_points().iter().map(|p| polyline::length(p)).sum();
            let candidate = (excess == 0.0, -excess, length, [i, j]);
            let better = best.is_none_or(|b| {
                (candidate.0, candidate.1, candidate.2) > (b.0, b.1, b.2) && (candidate.0 || !b.0)
            });
            if better {
                best = Some(candidate);
            }
        }
    }
    best.map(|(_, _, _, [i, j])| {
        let (a, b) = (found[i].pixel, found[j].pixel);
        if (a[0], a[1]) <= (b[0], b[1]) {
            [i, j]
        } else {
            [j, i]
        }
    })
}

/// YCrCb planes covering what the line extraction may read for any pair of markers (converted once).
pub fn marker_planes(rgb: &image::RgbImage, markers: &MarkerFrame, params: &VisionParams) -> ChromaPlanes {
    let pixels: Vec<Point2<f64>> = markers.markers.iter().map(MarkerDetection::pixel_point).collect();
    let min = pixels
        .iter()
        .fold(Point2::new(f64::INFINITY, f64::INFINITY), |a, p| a.inf(p));
    let max = pixels
        .iter()
        .fold(Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY), |a, p| a.sup(p));
    let margin = line::search_margin_px((max - min).norm(), &params.line);
    ChromaPlanes::new(
        rgb,
        (min.x - margin).floor() as i64,
        (min.y - margin).floor() as i64,
        (max.x + margin).ceil() as i64,
        (max.y + margin).ceil() as i64,
    )
}

fn line_ends(markers: &MarkerFrame, [start, end]: [usize; 2], params: &VisionParams) -> LineEnds {
    let (s, e) = (&markers.markers[start], &markers.markers[end]);
    LineEnds {
        start_px: s.pixel_point(),
        end_px: e.pixel_point(),
        start_radius_px: s.radius_px,
        end_radius_px: e.radius_px,
        sphere_radius_mm: params.markers.sphere_radius_mm,
    }
}

/// Moving average over `window_mm` of arc length (ends kept in place).
fn smooth_polyline(points: &[Point3<f64>], window_mm: f64) -> Vec<Point3<f64>> {
    if window_mm <= 0.0 || points.len() < 3 {
        return points.to_vec();
    }
    let arcs = polyline::arc_lengths(points);
    let half = 0.5 * window_mm;
    let total = arcs[arcs.len() - 1];
    (0..points.len())
        .map(|i| {
            // Shrink the window near the ends so that it stays centred (no pull towards the inside).
            let reach = half.min(arcs[i]).min(total - arcs[i]) + 1e-9;
            let mut first = i;
            while first > 0 && arcs[i] - arcs[first - 1] <= reach {
                first -= 1;
            }
            let mut last = i;
            while last + 1 < points.len() && arcs[last + 1] - arcs[i] <= reach {
                last += 1;
            }
            let sum: Vector3<f64> = points[first..=last].iter().map(|p| p.coords).sum();
            Point3::from(sum / (last - first + 1) as f64)
        })
        .collect()
}

/// Drops lifted points whose depth departs by more than `limit_mm` from the median depth of the
/// `half_window` points either side: the depth under a line point that touches an occluder's
/// silhouette can belong to the occluder or be a flying pixel, while the line's depth along the path
/// is continuous.
fn drop_depth_outliers(points: &[Point3<f64>], half_window: usize, limit_mm: f64) -> Vec<Point3<f64>> {
    if points.len() < 5 {
        return points.to_vec();
    }
    (0..points.len())
        .filter(|&i| {
            let from = i.saturating_sub(half_window);
            let to = (i + half_window + 1).min(points.len());
            let mut depths: Vec<f64> = points[from..to].iter().map(|p| p.z).collect();
            crate::depth::median_in_place(&mut depths).is_none_or(|m| (points[i].z - m).abs() <= limit_mm)
        })
        .map(|i| points[i])
        .collect()
}

/// Lifts one visible 2D piece to 3D: the 2D line every pixel, each point lifted, smoothed, resampled.
fn lift_piece(
    view: &DepthView<'_>,
    piece: &[Point2<f64>],
    params: &VisionParams,
    failures: &mut usize,
) -> Vec<Point3<f64>> {
    let dense = polyline::resample(piece, 1.0);
    let mut lifted = Vec::with_capacity(dense.len());
    for p in &dense {
        match view.lift(*p, &params.lift) {
            Some(q) => lifted.push(q),
            None => *failures += 1,
        }
    }
    let lifted = drop_depth_outliers(&lifted, 10, 3.0);
    if lifted.len() < 2 {
        return lifted;
    }
    let smoothed = smooth_polyline(&lifted, params.trajectory.smoothing_mm);
    polyline::resample(&smoothed, params.trajectory.step_mm)
}

/// Runs stages 2-4 on a frame whose images have the camera's size.
pub fn extract_sweep_path(
    frame: &RgbdFrame,
    camera: &CameraIntrinsics,
    params: &VisionParams,
) -> Result<DetectedPath, VisionError> {
    let mut timings = StageTimings::default();
    let mut clock = std::time::Instant::now();
    let mut lap = |slot: &mut f64| {
        *slot = clock.elapsed().as_secs_f64() * 1e3;
        clock = std::time::Instant::now();
    };
    let markers = detect_markers(&frame.ir, &frame.depth, camera, &params.markers);
    lap(&mut timings.markers_ms);
    if markers.markers.len() < 2 {
        return Err(VisionError::TooFewMarkers {
            found: markers.markers.len(),
            rejected: markers.rejected.len(),
            reasons: markers
                .rejected
                .iter()
                .map(|r| format!("{:?}", r.reason))
                .collect::<Vec<_>>()
                .join(", "),
        });
    }
    let planes = marker_planes(&frame.rgb, &markers, params);
    let end_markers = choose_end_markers(&planes, &markers, params).ok_or(VisionError::NoMarkerPair {
        markers: markers.markers.len(),
    })?;
    lap(&mut timings.end_markers_ms);
    let ends = line_ends(&markers, end_markers, params);
    let line = line::extract_line_in(&planes, &ends, &params.line).map_err(|source| VisionError::Line {
        start: end_markers[0],
        end: end_markers[1],
        source,
    })?;
    lap(&mut timings.line_ms);
    let view = DepthView::new(&frame.depth, camera);
    let mut failures = 0;
    let mut trajectory = Vec::new();
    let mut piece_starts = Vec::new();
    for piece in line.piece_points() {
        let lifted = lift_piece(&view, &piece, params, &mut failures);
        if lifted.len() >= 2 {
            piece_starts.push(trajectory.len());
            trajectory.extend(lifted);
        }
    }
    if trajectory.len() < 2 {
        return Err(VisionError::NoDepthOnLine);
    }
    lap(&mut timings.lift_ms);
    // The normal windows overlap heavily: undistort each pixel of their region once.
    let nearest_mm = trajectory
        .iter()
        .map(|p| p.z)
        .fold(f64::INFINITY, f64::min)
        .max(100.0);
    let reach = (camera.mean_focal_px() * params.normals.radius_mm / nearest_mm).ceil() + 2.0;
    let pixels: Vec<Point2<f64>> = line.polyline();
    let min = pixels
        .iter()
        .fold(Point2::new(f64::INFINITY, f64::INFINITY), |a, p| a.inf(p));
    let max = pixels
        .iter()
        .fold(Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY), |a, p| a.sup(p));
    let rays = camera.ray_patch(
        (min.x - reach).floor() as i64,
        (min.y - reach).floor() as i64,
        (max.x + reach).ceil() as i64,
        (max.y + reach).ceil() as i64,
    );
    let view = view.with_rays(&rays);
    let raw_normals = estimate_normals(&view, &trajectory, &params.normals);
    let normals_filled = raw_normals.iter().filter(|n| n.is_none()).count();
    let filled = fill_normal_gaps(&raw_normals).ok_or(VisionError::NoDepthOnLine)?;
    let (normals, normals_replaced) = if params.normals.method == crate::normals::NormalMethod::Robust {
        crate::normals::reject_normal_outliers(&filled, 5, 10.0)
    } else {
        (filled, 0)
    };
    lap(&mut timings.normals_ms);
    Ok(DetectedPath {
        markers,
        end_markers,
        line,
        trajectory_camera_mm: trajectory,
        piece_starts,
        normals_camera: normals,
        normals_filled,
        normals_replaced,
        lift_failures: failures,
        timings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smoothing_keeps_a_straight_line_and_its_ends() {
        let points: Vec<Point3<f64>> = (0..50)
            .map(|i| Point3::new(f64::from(i) * 0.7, 1.0, 500.0))
            .collect();
        let smoothed = smooth_polyline(&points, 4.0);
        for (a, b) in points.iter().zip(&smoothed) {
            assert!((a - b).norm() < 1e-9);
        }
    }
}
