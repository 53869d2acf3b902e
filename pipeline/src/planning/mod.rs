//! Sweep planning (paper Sec. II-D): key points (Eqs. 3-4), interval orientations (Algorithm 2)
//! and the executable sweep, the probe poses resampled along the path.
//!
//! ```text
//!   trajectory_mm[i], normals[i]      (any frame F: camera, base or object; outward unit normals)
//!        |  resample every sample_spacing_mm
//!        v
//!   key points  --Algorithm 2-->  intervals [K_j, K_j+1], one orientation each
//!        |
//!        v
//!   poses: F_from_probe every step_mm   (probe Z into the surface, X along the path)
//! ```
//!
//! Two methods share this pipeline ([`OrientationMethod`]):
//! - [`OrientationMethod::Paper`]: Eq. 4 on the unsigned start-end offset, Algorithm 2 with its
//!   `T_1` product criterion, one constant orientation per interval (the mean interval normal as
//!   Z), so the orientation jumps at every interval border.
//! - [`OrientationMethod::Blended`] (default): key points by a lateral Douglas-Peucker split
//!   (Eq. 3 applied recursively, see `key_points`), intervals of at least `min_interval_mm`, the
//!   probe Z from the *local* normal smoothed over `normal_smoothing_mm`, and the moving direction
//!   turned smoothly from one interval's direction to the next over `blend_length_mm` around each
//!   border (smoothstep in angle about the local normal), so consecutive poses differ by small steps.
//!
//! Defaults and their units. The paper gives no numbers for `T_k` and `T_1`, and both depend on the
//! sampling density of the path (`D(i)` is a per-sample difference, `T_1` multiplies an index
//! distance by a distance). We therefore resample the path at `sample_spacing_mm` = 2 mm first (about
//! the pixel footprint of a 1280x720 Kinect colour image at 0.8-1 m, the paper's setting) and choose:
//! - `T_k = 0.5 mm`: at 2 mm spacing `|D(k-1)| + |D(k)| = 2 mm (sin a1 + sin a2)` for a vertex whose
//!   two sides make angles `a1`, `a2` with the start-end axis, so `T_k` keeps turns whose sides
//!   leave/approach the axis at more than about 7 degrees each, while 0.5 mm is above the
//!   per-sample jitter of a smoothly drawn line.
//! - `T_1 = 200 mm` (index x mm): for a straight interval of length `L` at spacing `d` the product is
//!   `L^2 / d`, so `T_1 = 200` merges intervals shorter than `sqrt(200 * 2) = 20 mm`, about half the
//!   37.5 mm probe width (a shorter interval cannot hold a meaningfully different orientation).
//! - Improved: `key_point_tolerance_mm = 2 mm` (a turn must move the line at least 2 mm sideways from
//!   the chord; the drawn line's centre jitter and the depth noise are below 1 mm after the vision
//!   stage) and `min_interval_mm = 20 mm` (the same 20 mm as the paper default, as an arc length).
//!
//! Measured (the tests in `planning/tests.rs`): on 40 random zigzags with 0.3 mm jitter Eq. 4 takes
//! the jitter for turns (739 false key points) where the lateral Douglas-Peucker finds 124/124 turns,
//! none false, mean 0.5 mm off. The paper's one orientation per interval jumps by 67° at the borders
//! and is up to 8.4° off the local normal on a 120 mm cylinder; blended: at most 5.0° between 1 mm
//! poses and 1.0° off the normal (at the path's kinks; elsewhere far less).
//!
//! Frames: the planner is frame-agnostic; the poses are `F_from_probe` in the frame of the input points.

mod intervals;
mod key_points;
mod path;

pub use intervals::{
    SampleInterval, arc_length_intervals, interval_rotation, paper_intervals, probe_rotation,
};
pub use key_points::{lateral_split_key_points, paper_key_points, refine_borders, start_end_projection};
pub use path::{ArcPath, PathGap};

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3};

/// How the probe orientation along the sweep is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OrientationMethod {
    /// Paper Eq. 4 + Algorithm 2: one orientation per interval, jumps at the borders.
    Paper,
    /// Improved: local smoothed normals, lateral key points, headings blended across borders.
    #[default]
    Blended,
}

/// Parameters of [`plan_sweep`]; lengths in mm. See the module documentation for the defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanningParams {
    /// Which method computes key points, intervals and orientations.
    pub method: OrientationMethod,
    /// Distance between consecutive poses of the executable sweep, mm.
    pub step_mm: f64,
    /// Uniform resampling of the path before key-point detection, mm.
    pub sample_spacing_mm: f64,
    /// Paper `T_k` of Eq. 4, mm (on the path resampled at `sample_spacing_mm`).
    pub paper_t_k_mm: f64,
    /// Paper `T_1` of Algorithm 2, sample index x mm (at `sample_spacing_mm`).
    pub paper_t_1: f64,
    /// Improved key points: lateral offset from the chord that makes a turn, mm.
    pub key_point_tolerance_mm: f64,
    /// Improved merging: shortest interval, mm of arc length.
    pub min_interval_mm: f64,
    /// Improved: length over which the heading turns from one interval to the next, mm.
    pub blend_length_mm: f64,
    /// Improved: standard deviation of the Gaussian smoothing of the normals along the path, mm.
    pub normal_smoothing_mm: f64,
    /// Consecutive input points farther apart than this are a gap (line hidden), mm. `None`: three
    /// times the median input spacing, at least 2 mm.
    pub gap_threshold_mm: Option<f64>,
}

impl Default for PlanningParams {
    fn default() -> Self {
        Self {
            method: OrientationMethod::Blended,
            step_mm: 1.0,
            sample_spacing_mm: 2.0,
            paper_t_k_mm: 0.5,
            paper_t_1: 200.0,
            key_point_tolerance_mm: 2.0,
            min_interval_mm: 20.0,
            blend_length_mm: 20.0,
            normal_smoothing_mm: 5.0,
            gap_threshold_mm: None,
        }
    }
}

impl PlanningParams {
    /// The paper's method with the default thresholds.
    pub fn paper() -> Self {
        Self {
            method: OrientationMethod::Paper,
            ..Self::default()
        }
    }
}

/// The planned sweep. Indices refer to the input trajectory; poses are in the frame of the input
/// points (`F_from_probe`, e.g. `camera_from_probe`).
#[derive(Debug, Clone)]
pub struct SweepPlan {
    /// The method that produced it.
    pub method: OrientationMethod,
    /// Key points (interior turning points), input indices. Paper: every point that passes Eq. 4
    /// (before Algorithm 2's merging); blended: the interval borders after merging and refinement.
    pub key_point_indices: Vec<usize>,
    /// The key points' positions (on the resampled path), mm.
    pub key_points_mm: Vec<Point3<f64>>,
    /// Intervals after merging, `[start, end]` as input indices (consecutive intervals share a border).
    pub intervals: Vec<SampleInterval>,
    /// Arc length of each interval's `[start, end]` along the path, mm.
    pub interval_arcs_mm: Vec<(f64, f64)>,
    /// The paper's orientation of each interval (columns = probe X, Y, Z), also for the blended
    /// method (it is the orientation the blend reaches in the middle of a long interval, up to the
    /// local normal).
    pub interval_rotations: Vec<Rotation3<f64>>,
    /// The executable sweep: `F_from_probe` every `step_mm` from the start to the end point.
    pub poses: Vec<Isometry3<f64>>,
    /// Arc length of each pose along the path, mm.
    pub pose_arc_mm: Vec<f64>,
    /// Whether each pose lies in a gap of the input (bridged by a straight segment, not seen).
    pub pose_in_gap: Vec<bool>,
    /// The gaps of the input trajectory.
    pub gaps: Vec<PathGap>,
    /// Path length, mm.
    pub length_mm: f64,
}

/// What can make a plan impossible.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanningError {
    /// Fewer than two trajectory points.
    #[error("the trajectory has {found} point(s); at least 2 are needed")]
    TooFewPoints {
        /// Points given.
        found: usize,
    },
    /// One normal per trajectory point is needed.
    #[error("{normals} normals for {points} trajectory points; one normal per point is needed")]
    NormalCountMismatch {
        /// Trajectory points.
        points: usize,
        /// Normals.
        normals: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("trajectory point {index} is not finite: {point:?}")]
    NonFinitePoint {
        /// Input index.
        index: usize,
        /// The offending point.
        point: [f64; 3],
    },
    /// A normal is not finite or has zero length.
    #[error("normal {index} is not a finite non-zero vector: {normal:?}")]
    InvalidNormal {
        /// Input index.
        index: usize,
        /// The offending normal.
        normal: [f64; 3],
    },
    /// The path is shorter than one step / start and end coincide.
    #[error(
        "the trajectory is {length_mm:.3} mm long with start-end distance {span_mm:.3} mm; at least {min_mm} mm of each is needed"
    )]
    TooShort {
        /// Arc length, mm.
        length_mm: f64,
        /// Start-end distance, mm.
        span_mm: f64,
        /// The minimum (one step), mm.
        min_mm: f64,
    },
    /// A parameter is out of range.
    #[error("planning parameter `{name}` = {value} is invalid: {reason}")]
    InvalidParameter {
        /// Field of [`PlanningParams`].
        name: &'static str,
        /// Its value.
        value: f64,
        /// Why.
        reason: &'static str,
    },
    /// The path runs along the surface normal, so no moving direction exists in the surface.
    #[error("no probe orientation at arc length {arc_mm:.1} mm: the path runs along the surface normal")]
    PathAlongNormal {
        /// Where, mm along the path.
        arc_mm: f64,
    },
}

/// Plans the sweep along `trajectory_mm` (ordered from the start to the end marker) with one
/// outward surface normal per point. See the module documentation.
pub fn plan_sweep(
    trajectory_mm: &[Point3<f64>],
    normals: &[Vector3<f64>],
    params: &PlanningParams,
) -> Result<SweepPlan, PlanningError> {
    validate(trajectory_mm, normals, params)?;
    let input = ArcPath::new(trajectory_mm);
    let span_mm = (trajectory_mm[trajectory_mm.len() - 1] - trajectory_mm[0]).norm();
    let min_mm = params.step_mm.max(params.sample_spacing_mm);
    if input.length_mm() < min_mm || span_mm < min_mm {
        return Err(PlanningError::TooShort {
            length_mm: input.length_mm(),
            span_mm,
            min_mm,
        });
    }
    let unit_normals = path::consistent_normals(normals);
    let gap_threshold = params
        .gap_threshold_mm
        .unwrap_or_else(|| (3.0 * input.median_spacing_mm()).max(2.0));
    let gaps = input.gaps(gap_threshold);

    // The analysis path: uniform samples, so T_k, T_1 and the tolerances mean the same at any
    // input density; normals interpolated linearly between input points.
    let sample_arcs = input.uniform_arcs(params.sample_spacing_mm);
    let samples: Vec<Point3<f64>> = sample_arcs.iter().map(|&s| input.point_at(s)).collect();
    let sample_normals: Vec<Unit<Vector3<f64>>> = sample_arcs
        .iter()
        .map(|&s| match params.method {
            OrientationMethod::Paper => path::interpolated_normal(&input, &unit_normals, s),
            OrientationMethod::Blended => {
                path::smoothed_normal(&input, &unit_normals, s, params.normal_smoothing_mm)
            }
        })
        .collect();

    let (key_samples, sample_intervals) = match params.method {
        OrientationMethod::Paper => {
            let projection = start_end_projection(&samples).ok_or(PlanningError::TooShort {
                length_mm: input.length_mm(),
                span_mm,
                min_mm,
            })?;
            let y_p: Vec<f64> = projection.iter().map(|p| p.1).collect();
            let keys = paper_key_points(&y_p, params.paper_t_k_mm);
            let intervals = paper_intervals(&samples, &keys, params.paper_t_1);
            (keys, intervals)
        }
        OrientationMethod::Blended => {
            let keys = lateral_split_key_points(&samples, &sample_normals, params.key_point_tolerance_mm);
            let mut intervals = arc_length_intervals(&sample_arcs, &keys, params.min_interval_mm);
            refine_borders(&samples, &sample_normals, &mut intervals, 2);
            // The key points of the improved method are the borders that survive the merge.
            let borders = intervals.iter().skip(1).map(|&(start, _)| start).collect();
            (borders, intervals)
        }
    };

    let mut interval_rotations = Vec::with_capacity(sample_intervals.len());
    for &interval in &sample_intervals {
        let rotation =
            interval_rotation(&samples, &sample_normals, interval).ok_or(PlanningError::PathAlongNormal {
                arc_mm: sample_arcs[interval.0],
            })?;
        interval_rotations.push(rotation);
    }
    let interval_arcs_mm: Vec<(f64, f64)> = sample_intervals
        .iter()
        .map(|&(a, b)| (sample_arcs[a], sample_arcs[b]))
        .collect();

    let pose_arc_mm = input.uniform_arcs(params.step_mm);
    let mut poses = Vec::with_capacity(pose_arc_mm.len());
    for &s in &pose_arc_mm {
        let position = input.point_at(s);
        let rotation = match params.method {
            OrientationMethod::Paper => interval_rotations[interval_containing(&interval_arcs_mm, s)],
            OrientationMethod::Blended => {
                let normal = path::smoothed_normal(&input, &unit_normals, s, params.normal_smoothing_mm);
                let heading =
                    blended_heading(&samples, &sample_intervals, &interval_arcs_mm, s, &normal, params);
                probe_rotation(-normal, &heading).ok_or(PlanningError::PathAlongNormal { arc_mm: s })?
            }
        };
        poses.push(Isometry3::from_parts(
            Translation3::from(position.coords),
            UnitQuaternion::from_rotation_matrix(&rotation),
        ));
    }
    let pose_in_gap = pose_arc_mm.iter().map(|&s| path::in_gap(&gaps, s)).collect();

    Ok(SweepPlan {
        method: params.method,
        key_point_indices: key_samples
            .iter()
            .map(|&k| input.nearest_index(sample_arcs[k]))
            .collect(),
        key_points_mm: key_samples.iter().map(|&k| samples[k]).collect(),
        intervals: sample_intervals
            .iter()
            .map(|&(a, b)| {
                (
                    input.nearest_index(sample_arcs[a]),
                    input.nearest_index(sample_arcs[b]),
                )
            })
            .collect(),
        interval_arcs_mm,
        interval_rotations,
        poses,
        pose_arc_mm,
        pose_in_gap,
        gaps,
        length_mm: input.length_mm(),
    })
}

fn validate(
    trajectory_mm: &[Point3<f64>],
    normals: &[Vector3<f64>],
    params: &PlanningParams,
) -> Result<(), PlanningError> {
    if trajectory_mm.len() < 2 {
        return Err(PlanningError::TooFewPoints {
            found: trajectory_mm.len(),
        });
    }
    if normals.len() != trajectory_mm.len() {
        return Err(PlanningError::NormalCountMismatch {
            points: trajectory_mm.len(),
            normals: normals.len(),
        });
    }
    if let Some((index, p)) = trajectory_mm
        .iter()
        .enumerate()
        .find(|(_, p)| !p.coords.iter().all(|c| c.is_finite()))
    {
        return Err(PlanningError::NonFinitePoint {
            index,
            point: [p.x, p.y, p.z],
        });
    }
    if let Some((index, n)) = normals
        .iter()
        .enumerate()
        .find(|(_, n)| !n.iter().all(|c| c.is_finite()) || n.norm() < 1e-9)
    {
        return Err(PlanningError::InvalidNormal {
            index,
            normal: [n.x, n.y, n.z],
        });
    }
    let positive = [
        ("step_mm", params.step_mm),
        ("sample_spacing_mm", params.sample_spacing_mm),
    ];
    for (name, value) in positive {
        if !(value.is_finite() && value > 0.0) {
            return Err(PlanningError::InvalidParameter {
                name,
                value,
                reason: "must be a positive length",
            });
        }
    }
    let non_negative = [
        ("paper_t_k_mm", params.paper_t_k_mm),
        ("paper_t_1", params.paper_t_1),
        ("key_point_tolerance_mm", params.key_point_tolerance_mm),
        ("min_interval_mm", params.min_interval_mm),
        ("blend_length_mm", params.blend_length_mm),
        ("normal_smoothing_mm", params.normal_smoothing_mm),
        ("gap_threshold_mm", params.gap_threshold_mm.unwrap_or(0.0)),
    ];
    for (name, value) in non_negative {
        if !(value.is_finite() && value >= 0.0) {
            return Err(PlanningError::InvalidParameter {
                name,
                value,
                reason: "must be a finite length >= 0",
            });
        }
    }
    // Caps the work: the resampled path is length / spacing samples long.
    let length = ArcPath::new(trajectory_mm).length_mm();
    for (name, value) in [
        ("step_mm", params.step_mm),
        ("sample_spacing_mm", params.sample_spacing_mm),
    ] {
        if length / value > MAX_SAMPLES as f64 {
            return Err(PlanningError::InvalidParameter {
                name,
                value,
                reason: "too small for the path length (more than 1,000,000 samples)",
            });
        }
    }
    Ok(())
}

/// Upper bound on the resampled path / the pose count.
const MAX_SAMPLES: usize = 1_000_000;

/// The index of the interval whose arc range contains `s` (the later one at a shared border).
fn interval_containing(interval_arcs_mm: &[(f64, f64)], s: f64) -> usize {
    interval_arcs_mm
        .partition_point(|&(start, _)| start <= s)
        .saturating_sub(1)
        .min(interval_arcs_mm.len() - 1)
}

/// The moving direction at arc length `s`: the containing interval's chord direction, turned
/// towards the neighbouring interval's direction near a border. Both directions are projected onto
/// the plane normal to the local `normal`; the turn is a smoothstep in angle about the normal over
/// `[border - w, border + w]`, `w = min(blend/2, half of each adjacent interval)`.
fn blended_heading(
    samples: &[Point3<f64>],
    intervals: &[SampleInterval],
    interval_arcs_mm: &[(f64, f64)],
    s: f64,
    normal: &Unit<Vector3<f64>>,
    params: &PlanningParams,
) -> Vector3<f64> {
    let chord = |k: usize| samples[intervals[k].1] - samples[intervals[k].0];
    let half_length = |k: usize| 0.5 * (interval_arcs_mm[k].1 - interval_arcs_mm[k].0);
    let k = interval_containing(interval_arcs_mm, s);
    // The border this pose is nearest to: the end of interval k or its start.
    let (from, to, border) = if s >= interval_arcs_mm[k].0 + half_length(k) || k == 0 {
        (k, k + 1, interval_arcs_mm[k].1)
    } else {
        (k - 1, k, interval_arcs_mm[k].0)
    };
    if to >= intervals.len() {
        return chord(k);
    }
    let w = (0.5 * params.blend_length_mm)
        .min(half_length(from))
        .min(half_length(to));
    if w <= 0.0 || (s - border).abs() >= w {
        return chord(k);
    }
    let t = (s - (border - w)) / (2.0 * w);
    let u = t * t * (3.0 - 2.0 * t);
    let project = |v: Vector3<f64>| v - normal.into_inner() * v.dot(normal);
    let (a, b) = (project(chord(from)), project(chord(to)));
    let angle = a.cross(&b).dot(normal).atan2(a.dot(&b));
    UnitQuaternion::from_axis_angle(normal, u * angle) * a
}

/// Largest rotation between consecutive poses, degrees.
pub fn max_angular_step_deg(poses: &[Isometry3<f64>]) -> f64 {
    poses
        .windows(2)
        .map(|w| w[0].rotation.angle_to(&w[1].rotation).to_degrees())
        .fold(0.0, f64::max)
}

/// Angle between the probe Z axis of `pose` and the inward direction `-outward_normal`, degrees.
pub fn normal_deviation_deg(pose: &Isometry3<f64>, outward_normal: &Vector3<f64>) -> f64 {
    let z = pose.rotation * Vector3::z();
    let inward = -outward_normal.normalize();
    z.dot(&inward).clamp(-1.0, 1.0).acos().to_degrees()
}

#[cfg(test)]
mod tests;
