//! Splitting the path into intervals at the key points (paper Algorithm 2) and the per-interval
//! probe orientation.
//!
//! Our reading of Algorithm 2 (its pseudo-code is 1-based and leaves some cases open):
//! - `K = [start, key points..., end]` as sample indices; `j` indexes `K`, `m` is how many key
//!   points the interval that starts at `K[j]` currently spans.
//! - While `|K[j+m] - K[j]| * |P(K[j+m]) - P(K[j])| <= T_1` the candidate interval is too short:
//!   `m += 1` (the key point `K[j+m]` is skipped). Otherwise the interval `[K[j], K[j+m]]` is closed
//!   and `j += m`, `m = 1`.
//! - The pseudo-code indexes past the end when the remaining tail never exceeds `T_1`; we close the
//!   last interval at the end point and, if that tail is below `T_1` and an earlier interval exists,
//!   merge it into that earlier interval (the end point must end an interval).
//! - The normal sum runs over `i = K[j] .. K[j+m] - 1` (the pseudo-code's upper limit
//!   `I(j+m-1)` contradicts its divisor `I(j+m) - I(j)`, the count of that range); the mean is
//!   normalised (a mean of unit vectors is shorter than one).
//! - Probe Z is the mean normal pointing *into* the surface, `Y = Z x (P(K[j+m]) - P(K[j]))`
//!   normalised, `X = Y x Z`: a right-handed frame whose X is the interval direction projected
//!   onto the plane normal to Z.

use nalgebra::{Matrix3, Point3, Rotation3, Unit, Vector3};

/// A closed interval of sample indices `[start, end]`.
pub type SampleInterval = (usize, usize);

/// Paper Algorithm 2: merge key points that are too close (index distance times Euclidean
/// distance `<= t1`) and return the intervals between the surviving key points.
pub fn paper_intervals(points: &[Point3<f64>], key_points: &[usize], t1: f64) -> Vec<SampleInterval> {
    let last = points.len() - 1;
    let mut k: Vec<usize> = Vec::with_capacity(key_points.len() + 2);
    k.push(0);
    k.extend(key_points.iter().copied().filter(|&i| i > 0 && i < last));
    k.push(last);
    let closeness = |a: usize, b: usize| (b - a) as f64 * (points[b] - points[a]).norm();
    let mut intervals: Vec<SampleInterval> = Vec::new();
    let mut j = 0;
    let mut m = 1;
    while j < k.len() - 1 {
        let reached_end = j + m == k.len() - 1;
        if !reached_end && closeness(k[j], k[j + m]) <= t1 {
            m += 1;
            continue;
        }
        if reached_end && closeness(k[j], k[j + m]) <= t1 && !intervals.is_empty() {
            // A tail below T_1 joins the interval before it.
            if let Some(previous) = intervals.last_mut() {
                previous.1 = k[j + m];
            }
        } else {
            intervals.push((k[j], k[j + m]));
        }
        j += m;
        m = 1;
    }
    intervals
}

/// Improved merging: the same greedy scan as Algorithm 2 with the criterion an arc length, so the
/// threshold means the same at any sampling density: an interval is closed once it is at least
/// `min_length_mm` long; a shorter tail joins the interval before it.
pub fn arc_length_intervals(arc_mm: &[f64], key_points: &[usize], min_length_mm: f64) -> Vec<SampleInterval> {
    let last = arc_mm.len() - 1;
    let mut k: Vec<usize> = vec![0];
    k.extend(key_points.iter().copied().filter(|&i| i > 0 && i < last));
    k.push(last);
    let mut intervals: Vec<SampleInterval> = Vec::new();
    let mut start = 0;
    for (position, &index) in k.iter().enumerate().skip(1) {
        let long_enough = arc_mm[index] - arc_mm[k[start]] >= min_length_mm;
        let is_end = position == k.len() - 1;
        if long_enough || is_end {
            if is_end
                && !long_enough
                && let Some(previous) = intervals.last_mut()
            {
                previous.1 = index;
            } else {
                intervals.push((k[start], index));
            }
            start = position;
        }
    }
    intervals
}

/// The paper's per-interval orientation: Z = normalised mean of the (outward) normals over
/// `[start, end)` negated to point into the surface, `Y = Z x chord`, `X = Y x Z`. Columns of the
/// returned rotation are the probe X, Y, Z axes in the frame of the points. `None` when the chord
/// is parallel to the mean normal or the normals cancel.
pub fn interval_rotation(
    points: &[Point3<f64>],
    normals: &[Unit<Vector3<f64>>],
    interval: SampleInterval,
) -> Option<Rotation3<f64>> {
    let (start, end) = interval;
    let upper = end.max(start + 1);
    let mean: Vector3<f64> = normals[start..upper].iter().map(|n| n.into_inner()).sum();
    let z = Unit::try_new(-mean, 1e-9)?;
    probe_rotation(z, &(points[end] - points[start]))
}

/// The probe frame with axis `z` (into the surface) and moving direction `heading` projected
/// perpendicular to `z`: `Y = Z x heading`, `X = Y x Z`. `None` when `heading` is (nearly)
/// parallel to `z`.
pub fn probe_rotation(z: Unit<Vector3<f64>>, heading: &Vector3<f64>) -> Option<Rotation3<f64>> {
    let y = Unit::try_new(z.cross(heading), 1e-9)?;
    let x = y.cross(&z);
    Some(Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        x,
        y.into_inner(),
        z.into_inner(),
    ])))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight(n: usize, spacing: f64) -> Vec<Point3<f64>> {
        (0..n)
            .map(|i| Point3::new(i as f64 * spacing, 0.0, 0.0))
            .collect()
    }

    #[test]
    fn algorithm_2_merges_close_key_points() {
        // 101 samples 1 mm apart; T_1 = 400 means intervals shorter than 20 mm (20 samples * 20 mm).
        let points = straight(101, 1.0);
        let intervals = paper_intervals(&points, &[10, 50, 55, 90], 400.0);
        // 0-10 too short -> 0-50; 50-55 and 50-90 ... 50-90 is 40 mm: closed; 90-100 tail merges.
        assert_eq!(intervals, vec![(0, 50), (50, 100)]);
    }

    #[test]
    fn arc_length_merge_matches_on_uniform_samples() {
        let arc: Vec<f64> = (0..101).map(f64::from).collect();
        assert_eq!(
            arc_length_intervals(&arc, &[10, 50, 55, 90], 20.0),
            vec![(0, 50), (50, 100)]
        );
        assert_eq!(arc_length_intervals(&arc, &[], 20.0), vec![(0, 100)]);
        // A path shorter than the minimum is one interval.
        assert_eq!(arc_length_intervals(&arc[..6], &[2], 20.0), vec![(0, 5)]);
    }

    #[test]
    fn interval_rotation_is_right_handed_with_z_into_the_surface() {
        let points = straight(11, 1.0);
        let normals = vec![Unit::new_normalize(Vector3::z()); 11];
        let r = interval_rotation(&points, &normals, (0, 10)).expect("well posed");
        let m = r.matrix();
        assert!((m.column(0) - Vector3::x()).norm() < 1e-12);
        assert!((m.column(2) + Vector3::z()).norm() < 1e-12);
        assert!((m.determinant() - 1.0).abs() < 1e-12);
    }
}
