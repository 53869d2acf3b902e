//! Key points of the sweep path (paper Eqs. 3-4) and the improved detector.
//!
//! Paper: every path point is projected onto the start-end axis `X_p` (Eq. 3):
//! `x_p = (P - P_s) . X_p`, `y_p = |(P - P_s) x X_p|` (the distance from the start-end line), and
//! the key points are the samples where the first-order difference `D(i) = y_p(i+1) - y_p(i)`
//! changes sign with `|D(k-1)| + |D(k)| > T_k` (Eq. 4).
//!
//! Improved: the Ramer-Douglas-Peucker split applied to the *lateral* (in-surface) offset. Its first
//! split is exactly the paper's largest extremum of `y_p`; applied recursively it also finds turns
//! where `y_p` is monotonic, its tolerance is an amplitude in mm independent of the sampling density
//! (the paper's `|D|` shrinks with denser samples), and the lateral offset is signed across the
//! local surface normal, so a path that merely crosses the start-end line is not split there and a
//! bump of the surface (height, handled by the normals) is not a turn.

use nalgebra::{Point3, Unit, Vector3};

/// The paper's Eq. 3 for every point: `(x_p, y_p)`, mm. `None` when start and end coincide.
pub fn start_end_projection(points: &[Point3<f64>]) -> Option<Vec<(f64, f64)>> {
    let (first, last) = (points.first()?, points.last()?);
    let axis = Unit::try_new(last - first, 1e-9)?;
    Some(
        points
            .iter()
            .map(|p| {
                let v = p - first;
                (v.dot(&axis), v.cross(&axis).norm())
            })
            .collect(),
    )
}

/// The paper's Eq. 4: indices `k` (interior samples) where `D(k-1) D(k) <= 0` and
/// `|D(k-1)| + |D(k)| > threshold_mm`, on `y_p` from [`start_end_projection`].
///
/// A run of equal `y_p` samples (`D = 0`) satisfies the sign test at every sample of the run; only its
/// first sample is kept, so a plateau gives one key point.
pub fn paper_key_points(y_p: &[f64], threshold_mm: f64) -> Vec<usize> {
    let n = y_p.len();
    let mut keys: Vec<usize> = Vec::new();
    for k in 1..n.saturating_sub(1) {
        let before = y_p[k] - y_p[k - 1];
        let after = y_p[k + 1] - y_p[k];
        if before * after <= 0.0 && before.abs() + after.abs() > threshold_mm {
            if keys.last().is_some_and(|&last| last + 1 == k && before == 0.0) {
                continue;
            }
            keys.push(k);
        }
    }
    keys
}

/// Improved key points: recursive split of the path at the sample of largest lateral offset from
/// the chord of each piece while that offset exceeds `tolerance_mm`. The lateral direction of a
/// piece is across its chord within the surface: `normal x chord`, with `normal` the mean of the
/// piece's normals. Returns sorted interior indices into `points`.
pub fn lateral_split_key_points(
    points: &[Point3<f64>],
    normals: &[Unit<Vector3<f64>>],
    tolerance_mm: f64,
) -> Vec<usize> {
    let mut keys = Vec::new();
    if points.len() < 3 {
        return keys;
    }
    // An explicit stack instead of recursion: the depth is bounded by the number of samples, which
    // an untrusted path could make large.
    let mut pieces = vec![(0usize, points.len() - 1)];
    while let Some((a, b)) = pieces.pop() {
        if b <= a + 1 {
            continue;
        }
        if let Some((index, offset)) = farthest_lateral(points, normals, a, b)
            && offset > tolerance_mm
        {
            keys.push(index);
            pieces.push((a, index));
            pieces.push((index, b));
        }
    }
    keys.sort_unstable();
    keys
}

/// Moves every interior border of `intervals` to the sample of largest lateral offset from the chord
/// between its two neighbouring borders (one Douglas-Peucker step on the merged pair of intervals),
/// `passes` times. A recursive split of a noisy path can land a sample or two off a sharp turn and
/// then split again next to it; after merging, this puts the surviving border back onto the turn.
pub fn refine_borders(
    points: &[Point3<f64>],
    normals: &[Unit<Vector3<f64>>],
    intervals: &mut [(usize, usize)],
    passes: usize,
) {
    for _ in 0..passes {
        for k in 1..intervals.len() {
            let (a, c) = (intervals[k - 1].0, intervals[k].1);
            if let Some((index, _)) = farthest_lateral(points, normals, a, c) {
                intervals[k - 1].1 = index;
                intervals[k].0 = index;
            }
        }
    }
}

/// The interior sample of `points[a..=b]` with the largest lateral offset from the chord `a -> b`.
fn farthest_lateral(
    points: &[Point3<f64>],
    normals: &[Unit<Vector3<f64>>],
    a: usize,
    b: usize,
) -> Option<(usize, f64)> {
    let chord = points[b] - points[a];
    let mean_normal: Vector3<f64> = normals[a..=b].iter().map(|n| n.into_inner()).sum();
    // Lateral axis: in the surface, across the chord. When the chord is degenerate or runs along
    // the normal, fall back to the full distance from the chord line (the paper's y_p).
    let lateral = Unit::try_new(mean_normal.cross(&chord), 1e-9);
    let chord_axis = Unit::try_new(chord, 1e-9);
    let mut best: Option<(usize, f64)> = None;
    for i in (a + 1)..b {
        let v = points[i] - points[a];
        let offset = match (lateral, chord_axis) {
            (Some(lat), _) => v.dot(&lat).abs(),
            (None, Some(axis)) => v.cross(&axis).norm(),
            (None, None) => v.norm(),
        };
        if best.is_none_or(|(_, o)| offset > o) {
            best = Some((i, offset));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn zigzag(vertices: &[[f64; 2]], spacing: f64) -> (Vec<Point3<f64>>, Vec<usize>) {
        let mut points = vec![Point3::new(vertices[0][0], vertices[0][1], 0.0)];
        let mut vertex_indices = Vec::new();
        for w in vertices.windows(2) {
            let a = Point3::new(w[0][0], w[0][1], 0.0);
            let b = Point3::new(w[1][0], w[1][1], 0.0);
            let count = ((b - a).norm() / spacing).ceil() as usize;
            for k in 1..=count {
                points.push(a + (b - a) * (k as f64 / count as f64));
            }
            vertex_indices.push(points.len() - 1);
        }
        vertex_indices.pop();
        (points, vertex_indices)
    }

    #[test]
    fn paper_detector_finds_the_extrema_of_a_zigzag() {
        let (points, truth) = zigzag(&[[0.0, 0.0], [50.0, 20.0], [100.0, 0.0]], 2.0);
        let proj = start_end_projection(&points).expect("start != end");
        let y: Vec<f64> = proj.iter().map(|p| p.1).collect();
        let keys = paper_key_points(&y, 0.5);
        assert_eq!(keys, truth);
    }

    #[test]
    fn lateral_split_finds_monotonic_turns_the_paper_misses() {
        // y_p rises monotonically up to (60, 30): Eq. 4 has no extremum at the turn at (40, 5).
        let (points, truth) = zigzag(&[[0.0, 0.0], [40.0, 5.0], [60.0, 30.0], [100.0, 0.0]], 1.0);
        let normals = vec![Unit::new_normalize(Vector3::z()); points.len()];
        let proj = start_end_projection(&points).expect("start != end");
        let y: Vec<f64> = proj.iter().map(|p| p.1).collect();
        let paper = paper_key_points(&y, 0.2);
        assert_eq!(paper, vec![truth[1]]);
        assert_eq!(lateral_split_key_points(&points, &normals, 2.0), truth);
    }

    #[test]
    fn lateral_split_ignores_crossing_the_start_end_line() {
        // The path crosses the start-end line between its two turns; the unsigned y_p of Eq. 3 has a
        // V-shaped minimum there, which Eq. 4 takes for a key point.
        let (points, truth) = zigzag(&[[0.0, 0.0], [40.0, 0.0], [60.0, 30.0], [100.0, 30.0]], 1.0);
        let normals = vec![Unit::new_normalize(Vector3::z()); points.len()];
        let proj = start_end_projection(&points).expect("start != end");
        let y: Vec<f64> = proj.iter().map(|p| p.1).collect();
        let paper = paper_key_points(&y, 0.2);
        assert_eq!(paper.len(), 3, "{paper:?}");
        assert_eq!(lateral_split_key_points(&points, &normals, 2.0), truth);
    }
}
