//! The sweep path as a polyline parametrised by arc length: uniform resampling, gap detection and
//! normal interpolation / smoothing along the path.
//!
//! The trajectory handed to the planner is the *visible* part of the drawn line, so it can contain
//! gaps where the probe or the robot hid the line. A gap is bridged by the straight segment between
//! its two ends (the line continues under the occluder); the samples inside a gap are flagged so the
//! caller knows they were not seen.

use nalgebra::{Point3, Unit, Vector3};

/// One stretch of the path that the camera did not see (two consecutive input points far apart).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathGap {
    /// Index of the last input point before the gap.
    pub before_index: usize,
    /// Index of the first input point after the gap (`before_index + 1`).
    pub after_index: usize,
    /// Arc length of the gap's start along the bridged path, mm.
    pub start_arc_mm: f64,
    /// Length of the bridged straight segment, mm.
    pub length_mm: f64,
}

/// The input polyline with its cumulative arc length.
#[derive(Debug, Clone)]
pub struct ArcPath {
    /// The input points, in input order.
    pub points: Vec<Point3<f64>>,
    /// Cumulative arc length at each input point, mm (`arc_mm[0] == 0`).
    pub arc_mm: Vec<f64>,
}

impl ArcPath {
    /// Builds the arc-length table of `points` (at least one point).
    pub fn new(points: &[Point3<f64>]) -> Self {
        let mut arc_mm = Vec::with_capacity(points.len());
        let mut total = 0.0;
        for (i, p) in points.iter().enumerate() {
            if i > 0 {
                total += (p - points[i - 1]).norm();
            }
            arc_mm.push(total);
        }
        Self {
            points: points.to_vec(),
            arc_mm,
        }
    }

    /// Total length, mm.
    pub fn length_mm(&self) -> f64 {
        self.arc_mm.last().copied().unwrap_or(0.0)
    }

    /// The input segment containing arc length `s` (index of its first point) and the fraction along it.
    pub fn locate(&self, s: f64) -> (usize, f64) {
        let n = self.points.len();
        if n < 2 || s <= 0.0 {
            return (0, 0.0);
        }
        if s >= self.length_mm() {
            return (n - 2, 1.0);
        }
        // partition_point: the first index whose arc is > s; the segment starts one before it.
        let upper = self.arc_mm.partition_point(|&a| a <= s);
        let i = upper.saturating_sub(1).min(n - 2);
        let seg = self.arc_mm[i + 1] - self.arc_mm[i];
        let t = if seg > 0.0 {
            (s - self.arc_mm[i]) / seg
        } else {
            0.0
        };
        (i, t.clamp(0.0, 1.0))
    }

    /// The point at arc length `s` (linear interpolation between input points).
    pub fn point_at(&self, s: f64) -> Point3<f64> {
        if self.points.len() == 1 {
            return self.points[0];
        }
        let (i, t) = self.locate(s);
        self.points[i] + (self.points[i + 1] - self.points[i]) * t
    }

    /// The input point nearest in arc length to `s`.
    pub fn nearest_index(&self, s: f64) -> usize {
        if self.points.len() == 1 {
            return 0;
        }
        let (i, t) = self.locate(s);
        if t <= 0.5 { i } else { i + 1 }
    }

    /// Sample arc lengths from 0 to the end at `step_mm` (the last sample is exactly the end point).
    pub fn uniform_arcs(&self, step_mm: f64) -> Vec<f64> {
        let length = self.length_mm();
        let count = (length / step_mm).ceil().max(1.0) as usize;
        let step = length / count as f64;
        (0..=count).map(|k| k as f64 * step).collect()
    }

    /// Consecutive input points farther apart than `threshold_mm`.
    pub fn gaps(&self, threshold_mm: f64) -> Vec<PathGap> {
        (1..self.points.len())
            .filter_map(|i| {
                let length_mm = self.arc_mm[i] - self.arc_mm[i - 1];
                (length_mm > threshold_mm).then_some(PathGap {
                    before_index: i - 1,
                    after_index: i,
                    start_arc_mm: self.arc_mm[i - 1],
                    length_mm,
                })
            })
            .collect()
    }

    /// Median distance between consecutive input points, mm.
    pub fn median_spacing_mm(&self) -> f64 {
        let mut spacing: Vec<f64> = self.arc_mm.windows(2).map(|w| w[1] - w[0]).collect();
        if spacing.is_empty() {
            return 0.0;
        }
        spacing.sort_by(f64::total_cmp);
        spacing[spacing.len() / 2]
    }
}

/// Whether arc length `s` lies strictly inside one of `gaps`.
pub fn in_gap(gaps: &[PathGap], s: f64) -> bool {
    gaps.iter()
        .any(|g| s > g.start_arc_mm && s < g.start_arc_mm + g.length_mm)
}

/// Normals at arc length `s` by linear interpolation of the input normals (renormalised).
pub fn interpolated_normal(path: &ArcPath, normals: &[Unit<Vector3<f64>>], s: f64) -> Unit<Vector3<f64>> {
    if normals.len() == 1 {
        return normals[0];
    }
    let (i, t) = path.locate(s);
    let blended = normals[i].into_inner() * (1.0 - t) + normals[i + 1].into_inner() * t;
    Unit::try_new(blended, 1e-9).unwrap_or(if t < 0.5 { normals[i] } else { normals[i + 1] })
}

/// The input normals around arc length `s` smoothed by a local *linear* Gaussian-weighted fit
/// (standard deviation `sigma_mm`, window +-3 sigma) evaluated at `s`, renormalised. A local linear
/// fit has no first-order bias where the window is one-sided (the path's ends, a gap's edges), unlike
/// a weighted mean, which lags by about 0.8 sigma times the normal's rate of turn there. Inside a gap
/// wider than the window (no input normal near `s`) it falls back to interpolating between the gap's
/// ends.
pub fn smoothed_normal(
    path: &ArcPath,
    normals: &[Unit<Vector3<f64>>],
    s: f64,
    sigma_mm: f64,
) -> Unit<Vector3<f64>> {
    if sigma_mm <= 0.0 {
        return interpolated_normal(path, normals, s);
    }
    let half_window = 3.0 * sigma_mm;
    let first = path.arc_mm.partition_point(|&a| a < s - half_window);
    let last = path.arc_mm.partition_point(|&a| a <= s + half_window);
    // Weighted sums for n(u) = a + b u with u = arc - s: S_k = sum w u^k, T_k = sum w u^k n.
    let (mut s0, mut s1, mut s2) = (0.0, 0.0, 0.0);
    let (mut t0, mut t1) = (Vector3::zeros(), Vector3::zeros());
    for (arc, normal) in path.arc_mm[first..last].iter().zip(&normals[first..last]) {
        let u = arc - s;
        let d = u / sigma_mm;
        let w = (-0.5 * d * d).exp();
        let n = normal.into_inner();
        s0 += w;
        s1 += w * u;
        s2 += w * u * u;
        t0 += n * w;
        t1 += n * (w * u);
    }
    if s0 < 1e-6 {
        return interpolated_normal(path, normals, s);
    }
    let determinant = s0 * s2 - s1 * s1;
    // A well-spread window: the intercept of the linear fit. Samples bunched at one arc length (or
    // a single one) cannot carry a slope: fall back to the weighted mean.
    let fitted = if determinant > 1e-9 * s0 * s0 * sigma_mm * sigma_mm {
        (t0 * s2 - t1 * s1) / determinant
    } else {
        t0 / s0
    };
    Unit::try_new(fitted, 1e-9).unwrap_or_else(|| interpolated_normal(path, normals, s))
}

/// Flips the normals that disagree with the majority direction (a local plane fit has no sign),
/// so that all point to the same side of the surface as their sum does.
pub fn consistent_normals(normals: &[Vector3<f64>]) -> Vec<Unit<Vector3<f64>>> {
    let units: Vec<Unit<Vector3<f64>>> = normals.iter().map(|n| Unit::new_normalize(*n)).collect();
    // The majority side: the principal direction of the (sign-free) normal scatter, signed so that
    // most normals agree with it. Using the scatter matrix instead of the plain sum keeps this
    // right even when a large share of the normals is flipped.
    let scatter = units.iter().fold(nalgebra::Matrix3::zeros(), |acc, n| {
        acc + n.into_inner() * n.into_inner().transpose()
    });
    let eigen = scatter.symmetric_eigen();
    let principal = eigen.eigenvectors.column(eigen.eigenvalues.imax()).into_owned();
    let agreeing = units.iter().filter(|n| n.dot(&principal) >= 0.0).count();
    let majority = if 2 * agreeing >= units.len() {
        principal
    } else {
        -principal
    };
    units
        .into_iter()
        .map(|n| if n.dot(&majority) < 0.0 { -n } else { n })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locate_and_point_at_follow_the_polyline() {
        let path = ArcPath::new(&[
            Point3::origin(),
            Point3::new(10.0, 0.0, 0.0),
            Point3::new(10.0, 5.0, 0.0),
        ]);
        assert!((path.length_mm() - 15.0).abs() < 1e-12);
        let p = path.point_at(12.0);
        assert!((p - Point3::new(10.0, 2.0, 0.0)).norm() < 1e-12);
        assert_eq!(path.nearest_index(4.0), 0);
        assert_eq!(path.nearest_index(6.0), 1);
        let arcs = path.uniform_arcs(2.0);
        assert_eq!(arcs.len(), 9);
        assert!((arcs[8] - 15.0).abs() < 1e-12);
    }

    #[test]
    fn gaps_are_found_where_points_jump() {
        let path = ArcPath::new(&[
            Point3::origin(),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(31.0, 0.0, 0.0),
            Point3::new(32.0, 0.0, 0.0),
        ]);
        let gaps = path.gaps(5.0);
        assert_eq!(gaps.len(), 1);
        assert_eq!(gaps[0].before_index, 1);
        assert!((gaps[0].length_mm - 30.0).abs() < 1e-12);
        assert!(in_gap(&gaps, 10.0));
        assert!(!in_gap(&gaps, 0.5));
    }

    #[test]
    fn flipped_normals_are_made_consistent() {
        let mut normals = vec![Vector3::z(); 10];
        normals[3] = -Vector3::z();
        normals[7] = Vector3::new(0.1, 0.0, -1.0);
        let fixed = consistent_normals(&normals);
        assert!(fixed.iter().all(|n| n.z > 0.9));
    }
}
