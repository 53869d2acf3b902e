//! Polyline helpers shared by the line extraction, the 3D lift, the renderer's ground truth and the
//! tests: arc length, closest points, resampling. Generic over the dimension (2D pixels, 3D mm).

use nalgebra::Point;

/// Cumulative arc length at each vertex (the first is 0).
pub fn arc_lengths<const D: usize>(line: &[Point<f64, D>]) -> Vec<f64> {
    let mut total = 0.0;
    let mut lengths = Vec::with_capacity(line.len());
    for (i, p) in line.iter().enumerate() {
        if i > 0 {
            total += (p - line[i - 1]).norm();
        }
        lengths.push(total);
    }
    lengths
}

/// Total length.
pub fn length<const D: usize>(line: &[Point<f64, D>]) -> f64 {
    line.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

/// The closest point of segment `a..b` to `p`, as the fraction along the segment.
pub fn closest_on_segment<const D: usize>(p: &Point<f64, D>, a: &Point<f64, D>, b: &Point<f64, D>) -> f64 {
    let ab = b - a;
    let length_squared = ab.norm_squared();
    if length_squared <= f64::EPSILON {
        return 0.0;
    }
    ((p - a).dot(&ab) / length_squared).clamp(0.0, 1.0)
}

/// Where on a polyline the closest point to a query lies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Closest<const D: usize> {
    /// Distance from the query to the polyline.
    pub distance: f64,
    /// Arc length of the closest point from the polyline's start.
    pub arc_length: f64,
    /// Index of the segment that holds it.
    pub segment: usize,
    /// The closest point.
    pub point: Point<f64, D>,
}

/// The closest point of a polyline to `p`; `None` for an empty polyline.
pub fn closest<const D: usize>(p: &Point<f64, D>, line: &[Point<f64, D>]) -> Option<Closest<D>> {
    match line {
        [] => None,
        [only] => Some(Closest {
            distance: (p - only).norm(),
            arc_length: 0.0,
            segment: 0,
            point: *only,
        }),
        _ => {
            let mut best: Option<Closest<D>> = None;
            let mut start_arc = 0.0;
            for (segment, w) in line.windows(2).enumerate() {
                let fraction = closest_on_segment(p, &w[0], &w[1]);
                let point = w[0] + (w[1] - w[0]) * fraction;
                let distance = (p - point).norm();
                let segment_length = (w[1] - w[0]).norm();
                if best.is_none_or(|b| distance < b.distance) {
                    best = Some(Closest {
                        distance,
                        arc_length: start_arc + fraction * segment_length,
                        segment,
                        point,
                    });
                }
                start_arc += segment_length;
            }
            best
        }
    }
}

/// Distance from `p` to a polyline (infinite for an empty one).
pub fn distance_to<const D: usize>(p: &Point<f64, D>, line: &[Point<f64, D>]) -> f64 {
    closest(p, line).map_or(f64::INFINITY, |c| c.distance)
}

/// The point at arc length `s` (clamped to the ends); `None` for an empty polyline.
pub fn point_at<const D: usize>(line: &[Point<f64, D>], lengths: &[f64], s: f64) -> Option<Point<f64, D>> {
    let last = *lengths.last()?;
    let s = s.clamp(0.0, last);
    let upper = lengths
        .partition_point(|l| *l < s)
        .clamp(1, line.len().max(2) - 1);
    if line.len() == 1 {
        return Some(line[0]);
    }
    let (l0, l1) = (lengths[upper - 1], lengths[upper]);
    let fraction = if l1 > l0 { (s - l0) / (l1 - l0) } else { 0.0 };
    Some(line[upper - 1] + (line[upper] - line[upper - 1]) * fraction)
}

/// Resamples a polyline at equal arc-length steps (both ends kept); `step` must be positive.
pub fn resample<const D: usize>(line: &[Point<f64, D>], step: f64) -> Vec<Point<f64, D>> {
    if line.len() < 2 || step <= 0.0 || !step.is_finite() {
        return line.to_vec();
    }
    let lengths = arc_lengths(line);
    let total = lengths[lengths.len() - 1];
    let count = (total / step).ceil().max(1.0) as usize;
    (0..=count)
        .filter_map(|i| point_at(line, &lengths, total * i as f64 / count as f64))
        .collect()
}

/// Distances from every point of `samples` to `reference`: mean, standard deviation, maximum.
pub fn distance_stats<const D: usize>(samples: &[Point<f64, D>], reference: &[Point<f64, D>]) -> ErrorStats {
    ErrorStats::of(samples.iter().map(|p| distance_to(p, reference)))
}

/// Mean, standard deviation and maximum of a set of errors.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ErrorStats {
    /// Mean.
    pub mean: f64,
    /// Population standard deviation.
    pub sd: f64,
    /// Maximum.
    pub max: f64,
    /// Number of values.
    pub count: usize,
}

impl ErrorStats {
    /// Statistics of the values (all zero for none).
    pub fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let values: Vec<f64> = values.into_iter().collect();
        if values.is_empty() {
            return Self::default();
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let variance = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        Self {
            mean,
            sd: variance.sqrt(),
            max: values.iter().copied().fold(0.0, f64::max),
            count: values.len(),
        }
    }
}

impl std::fmt::Display for ErrorStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:.3} ± {:.3} (max {:.3}, n = {})",
            self.mean, self.sd, self.max, self.count
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point2;

    #[test]
    fn resampling_keeps_length_and_ends() {
        let line = [
            Point2::new(0.0, 0.0),
            Point2::new(10.0, 0.0),
            Point2::new(10.0, 5.0),
        ];
        let resampled = resample(&line, 1.0);
        assert_eq!(resampled.len(), 16);
        assert!((length(&resampled) - 15.0).abs() < 1e-9);
        assert!((resampled[15] - line[2]).norm() < 1e-12);
        let c = closest(&Point2::new(12.0, 3.0), &line).expect("non-empty");
        assert!((c.distance - 2.0).abs() < 1e-12 && (c.arc_length - 13.0).abs() < 1e-12);
    }
}
