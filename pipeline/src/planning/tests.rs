//! Measured properties of [`plan_sweep`] on synthetic paths with known geometry: key-point index
//! errors, smoothness (paper vs blended), orthonormality, deviation from the local normal, gaps,
//! straight and short lines, noisy and flipped normals, bad input.

use super::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A cylindrical skin surface about the x axis, top at z = 0: `z = sqrt(R^2 - y^2) - R`.
struct Cylinder {
    radius_mm: f64,
}

impl Cylinder {
    fn point(&self, x: f64, y: f64) -> Point3<f64> {
        Point3::new(
            x,
            y,
            (self.radius_mm * self.radius_mm - y * y).sqrt() - self.radius_mm,
        )
    }
    fn outward_normal(&self, p: &Point3<f64>) -> Vector3<f64> {
        Vector3::new(0.0, p.y, p.z + self.radius_mm) / self.radius_mm
    }
}

/// Dense samples (about `spacing` mm in xy) of the polyline through `vertices_xy`, projected onto the
/// surface; returns the points and the sample index of each interior vertex.
fn polyline_on(surface: &Cylinder, vertices_xy: &[[f64; 2]], spacing: f64) -> (Vec<Point3<f64>>, Vec<usize>) {
    let mut xy = vec![vertices_xy[0]];
    let mut vertex_indices = Vec::new();
    for w in vertices_xy.windows(2) {
        let (dx, dy) = (w[1][0] - w[0][0], w[1][1] - w[0][1]);
        let count = ((dx * dx + dy * dy).sqrt() / spacing).ceil() as usize;
        for k in 1..=count {
            let t = k as f64 / count as f64;
            xy.push([w[0][0] + dx * t, w[0][1] + dy * t]);
        }
        vertex_indices.push(xy.len() - 1);
    }
    vertex_indices.pop();
    (
        xy.iter().map(|p| surface.point(p[0], p[1])).collect(),
        vertex_indices,
    )
}

/// A random zigzag: 2-4 turns with alternating lateral offsets of 8-25 mm, 220-300 mm long.
fn random_zigzag(rng: &mut ChaCha8Rng) -> Vec<[f64; 2]> {
    let turns = rng.random_range(2..=4);
    let length = rng.random_range(220.0..300.0);
    let mut vertices = vec![[-length / 2.0, rng.random_range(-5.0..5.0)]];
    let mut sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    for k in 1..=turns {
        let x = -length / 2.0 + length * (k as f64 + rng.random_range(-0.2..0.2)) / (turns as f64 + 1.0);
        vertices.push([x, sign * rng.random_range(8.0..25.0)]);
        sign = -sign;
    }
    vertices.push([length / 2.0, rng.random_range(-5.0..5.0)]);
    vertices
}

fn assert_orthonormal(plan: &SweepPlan) {
    for pose in &plan.poses {
        let m = pose.rotation.to_rotation_matrix().into_inner();
        assert!((m.transpose() * m - nalgebra::Matrix3::identity()).norm() < 1e-9);
        assert!((m.determinant() - 1.0).abs() < 1e-9);
    }
}

/// Deviation of each pose's Z from the true inward normal at the pose's position.
fn normal_deviations(surface: &Cylinder, plan: &SweepPlan) -> Vec<f64> {
    plan.poses
        .iter()
        .map(|pose| {
            normal_deviation_deg(
                pose,
                &surface.outward_normal(&Point3::from(pose.translation.vector)),
            )
        })
        .collect()
}

/// Angle between the probe X axis and the true path direction (finite difference of the exact
/// polyline), degrees, at each pose.
fn heading_errors(plan: &SweepPlan) -> Vec<f64> {
    plan.poses
        .windows(2)
        .map(|w| {
            let direction = (w[1].translation.vector - w[0].translation.vector).normalize();
            let x = w[0].rotation * Vector3::x();
            let z = w[0].rotation * Vector3::z();
            let in_plane = (direction - z * direction.dot(&z)).normalize();
            x.dot(&in_plane).clamp(-1.0, 1.0).acos().to_degrees()
        })
        .collect()
}

/// Recall (true turns found within `tolerance_mm` of arc length), false positives (key points
/// farther than that from every true turn) and the arc-length errors of the found turns.
fn score_key_points(
    arc: &ArcPath,
    found: &[usize],
    truth: &[usize],
    tolerance_mm: f64,
) -> (usize, usize, Vec<f64>) {
    let distance = |a: usize, b: usize| (arc.arc_mm[a] - arc.arc_mm[b]).abs();
    let mut errors = Vec::new();
    for &t in truth {
        if let Some(best) = found.iter().map(|&f| distance(f, t)).min_by(f64::total_cmp)
            && best <= tolerance_mm
        {
            errors.push(best);
        }
    }
    let false_positives = found
        .iter()
        .filter(|&&f| truth.iter().all(|&t| distance(f, t) > tolerance_mm))
        .count();
    (errors.len(), false_positives, errors)
}

#[test]
fn key_points_of_random_zigzags_are_found_at_the_turns() {
    let surface = Cylinder { radius_mm: 200.0 };
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let trials = 40;
    let mut truth_count = 0;
    // (found, false positives, errors) for improved, paper.
    let mut totals = [(0, 0, Vec::new()), (0, 0, Vec::new())];
    for _ in 0..trials {
        let vertices = random_zigzag(&mut rng);
        let (mut points, truth) = polyline_on(&surface, &vertices, 1.0);
        // The drawn line's centre jitters sideways: 0.3 mm sd (uniform), independent per sample.
        for p in &mut points {
            p.y += rng.random_range(-0.5..0.5) * 0.3 * 12f64.sqrt();
        }
        let normals: Vec<Vector3<f64>> = points.iter().map(|p| surface.outward_normal(p)).collect();
        let arc = ArcPath::new(&points);
        truth_count += truth.len();
        for (params, total) in [PlanningParams::default(), PlanningParams::paper()]
            .iter()
            .zip(&mut totals)
        {
            let plan = plan_sweep(&points, &normals, params).expect("valid path");
            let (found, false_positives, errors) =
                score_key_points(&arc, &plan.key_point_indices, &truth, 6.0);
            total.0 += found;
            total.1 += false_positives;
            total.2.extend(errors);
        }
    }
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let [improved, paper] = &totals;
    eprintln!(
        "key points over {trials} random zigzags ({truth_count} turns, 0.3 mm lateral jitter): \
         improved found {}/{truth_count}, {} false, error mean {:.2} max {:.2} mm; \
         paper (Eq. 4) found {}/{truth_count}, {} false, error mean {:.2} max {:.2} mm",
        improved.0,
        improved.1,
        mean(&improved.2),
        max(&improved.2),
        paper.0,
        paper.1,
        mean(&paper.2),
        max(&paper.2)
    );
    assert_eq!(improved.0, truth_count);
    assert_eq!(improved.1, 0);
    // One analysis sample is 2 mm: the turn is found within two samples.
    assert!(max(&improved.2) <= 4.0, "{}", max(&improved.2));
    // The paper's per-sample difference test takes the jitter's extrema for turns.
    assert!(paper.1 > trials, "{}", paper.1);
}

#[test]
fn blended_sweep_is_smooth_and_follows_the_local_normal() {
    let surface = Cylinder { radius_mm: 120.0 };
    let vertices = [
        [-140.0, -5.0],
        [-70.0, 30.0],
        [0.0, -20.0],
        [70.0, 25.0],
        [140.0, 4.0],
    ];
    let (points, _) = polyline_on(&surface, &vertices, 1.0);
    let normals: Vec<Vector3<f64>> = points.iter().map(|p| surface.outward_normal(p)).collect();
    let paper = plan_sweep(&points, &normals, &PlanningParams::paper()).expect("paper plan");
    let blended = plan_sweep(&points, &normals, &PlanningParams::default()).expect("blended plan");
    assert_orthonormal(&paper);
    assert_orthonormal(&blended);
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    let (paper_step, blended_step) = (
        max_angular_step_deg(&paper.poses),
        max_angular_step_deg(&blended.poses),
    );
    let (paper_normal, blended_normal) = (
        max(&normal_deviations(&surface, &paper)),
        max(&normal_deviations(&surface, &blended)),
    );
    eprintln!(
        "step 1 mm: max angular step paper {paper_step:.2} deg, blended {blended_step:.2} deg; \
         max deviation from the local normal paper {paper_normal:.2} deg, blended {blended_normal:.2} deg"
    );
    // The turns are about 50-75 degrees; the paper jumps by that at the borders.
    assert!(paper_step > 30.0, "{paper_step}");
    // Blended: smoothstep over 20 mm peaks at 1.5 x turn / 20 mm per mm, plus the normal's own turn.
    assert!(blended_step < 6.0, "{blended_step}");
    assert!(paper_normal > 8.0, "{paper_normal}");
    // The path's vertices are kinks of n(s) on the cylinder (dn/ds flips sign with the y-rate); the
    // 5 mm smoothing rounds each kink by about sigma / sqrt(2 pi) x the slope change, ~1 degree here.
    let worst_arc = blended.pose_arc_mm[normal_deviations(&surface, &blended)
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map_or(0, |(i, _)| i)];
    let nearest_border = blended
        .interval_arcs_mm
        .iter()
        .map(|(_, b)| (b - worst_arc).abs())
        .fold(f64::MAX, f64::min);
    assert!(
        nearest_border < 5.0,
        "worst at {worst_arc} mm, {nearest_border} mm from a turn"
    );
    assert!(blended_normal < 1.5, "{blended_normal}");
    // Away from the blends the probe X follows the path direction.
    let headings = heading_errors(&blended);
    let far_from_borders: Vec<f64> = blended
        .pose_arc_mm
        .iter()
        .zip(&headings)
        .filter(|(s, _)| {
            blended
                .interval_arcs_mm
                .iter()
                .all(|(a, b)| (*s - a).abs() > 15.0 && (*s - b).abs() > 15.0)
        })
        .map(|(_, &e)| e)
        .collect();
    assert!(max(&far_from_borders) < 3.0, "{}", max(&far_from_borders));
}

#[test]
fn noisy_and_flipped_normals_are_smoothed() {
    let surface = Cylinder { radius_mm: 120.0 };
    let (points, _) = polyline_on(&surface, &[[-100.0, -30.0], [0.0, 30.0], [100.0, -30.0]], 1.0);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let normals: Vec<Vector3<f64>> = points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            // 5 degrees sd on each of two axes (7 degrees rms in all), and every 7th normal flipped.
            let noise = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), 0.0)
                * 0.087
                * 3f64.sqrt();
            let n = (surface.outward_normal(p) + noise).normalize();
            if i % 7 == 3 { -n } else { n }
        })
        .collect();
    let plan = plan_sweep(&points, &normals, &PlanningParams::default()).expect("plan");
    assert_orthonormal(&plan);
    let deviations = normal_deviations(&surface, &plan);
    let max = deviations.iter().copied().fold(0.0, f64::max);
    let rms = (deviations.iter().map(|d| d * d).sum::<f64>() / deviations.len() as f64).sqrt();
    eprintln!(
        "noisy normals (7 deg rms, 1/7 flipped): deviation of Z from the true normal rms {rms:.2} max {max:.2} deg"
    );
    assert!(rms < 2.0, "{rms}");
    assert!(max < 5.0, "{max}");
}

#[test]
fn gaps_are_bridged_and_flagged() {
    let surface = Cylinder { radius_mm: 150.0 };
    let (points, _) = polyline_on(&surface, &[[-120.0, 0.0], [120.0, 10.0]], 1.0);
    let length = ArcPath::new(&points).length_mm();
    // The probe hides 40 mm in the middle.
    let visible: Vec<Point3<f64>> = points
        .iter()
        .copied()
        .filter(|p| !(p.x > -20.0 && p.x < 20.0))
        .collect();
    let normals: Vec<Vector3<f64>> = visible.iter().map(|p| surface.outward_normal(p)).collect();
    let plan = plan_sweep(&visible, &normals, &PlanningParams::default()).expect("plan");
    assert_eq!(plan.gaps.len(), 1);
    assert!(
        (plan.gaps[0].length_mm - 40.0).abs() < 2.5,
        "{}",
        plan.gaps[0].length_mm
    );
    assert!((plan.length_mm - length).abs() < 0.5);
    let flagged: Vec<f64> = plan
        .pose_arc_mm
        .iter()
        .zip(&plan.pose_in_gap)
        .filter(|(_, g)| **g)
        .map(|(s, _)| *s)
        .collect();
    assert!(flagged.len() >= 37 && flagged.len() <= 41, "{}", flagged.len());
    // The bridge is a chord of the surface: below it by at most R (1 - cos(half angle)), < 0.1 mm here.
    let worst = plan
        .poses
        .iter()
        .map(|pose| {
            let p = pose.translation.vector;
            (p.z - surface.point(p.x, p.y).z).abs()
        })
        .fold(0.0, f64::max);
    assert!(worst < 0.1, "{worst}");
    assert!(max_angular_step_deg(&plan.poses) < 1.0);
}

#[test]
fn straight_and_short_lines() {
    let surface = Cylinder { radius_mm: 150.0 };
    let (points, _) = polyline_on(&surface, &[[-50.0, 0.0], [50.0, 0.0]], 1.0);
    let normals: Vec<Vector3<f64>> = points.iter().map(|p| surface.outward_normal(p)).collect();
    for params in [PlanningParams::default(), PlanningParams::paper()] {
        let plan = plan_sweep(&points, &normals, &params).expect("straight plan");
        assert!(plan.key_point_indices.is_empty());
        assert_eq!(plan.intervals, vec![(0, points.len() - 1)]);
        assert_eq!(plan.poses.len(), 101);
        for pose in &plan.poses {
            assert!((pose.rotation * Vector3::x() - Vector3::x()).norm() < 1e-9);
            assert!((pose.rotation * Vector3::z() + Vector3::z()).norm() < 1e-9);
        }
    }
    // Two points 5 mm apart: one interval, six poses.
    let short = [Point3::new(0.0, 0.0, 0.0), Point3::new(5.0, 0.0, 0.0)];
    let up = [Vector3::z(), Vector3::z()];
    let plan = plan_sweep(&short, &up, &PlanningParams::default()).expect("short plan");
    assert_eq!(plan.poses.len(), 6);
    // Shorter than one analysis sample: an error, not a plan.
    let tiny = [Point3::new(0.0, 0.0, 0.0), Point3::new(0.5, 0.0, 0.0)];
    assert!(matches!(
        plan_sweep(&tiny, &up, &PlanningParams::default()),
        Err(PlanningError::TooShort { .. })
    ));
}

#[test]
fn bad_input_is_an_error() {
    let up = [Vector3::z(); 3];
    let points = [
        Point3::new(0.0, 0.0, 0.0),
        Point3::new(10.0, 0.0, 0.0),
        Point3::new(20.0, 0.0, 0.0),
    ];
    let params = PlanningParams::default();
    assert!(matches!(
        plan_sweep(&points[..1], &up[..1], &params),
        Err(PlanningError::TooFewPoints { found: 1 })
    ));
    assert!(matches!(
        plan_sweep(&points, &up[..2], &params),
        Err(PlanningError::NormalCountMismatch { .. })
    ));
    let mut nan = points;
    nan[1].y = f64::NAN;
    assert!(matches!(
        plan_sweep(&nan, &up, &params),
        Err(PlanningError::NonFinitePoint { index: 1, .. })
    ));
    let zero = [Vector3::z(), Vector3::zeros(), Vector3::z()];
    assert!(matches!(
        plan_sweep(&points, &zero, &params),
        Err(PlanningError::InvalidNormal { index: 1, .. })
    ));
    // A closed loop has no start-end axis.
    let looped = [
        Point3::new(0.0, 0.0, 0.0),
        Point3::new(10.0, 0.0, 0.0),
        Point3::new(0.0, 0.0, 0.0),
    ];
    assert!(matches!(
        plan_sweep(&looped, &up, &params),
        Err(PlanningError::TooShort { .. })
    ));
    let bad_step = PlanningParams {
        step_mm: 0.0,
        ..PlanningParams::default()
    };
    assert!(matches!(
        plan_sweep(&points, &up, &bad_step),
        Err(PlanningError::InvalidParameter { name: "step_mm", .. })
    ));
    // A path straight down the normal has no moving direction.
    let down = [Point3::new(0.0, 0.0, 0.0), Point3::new(0.0, 0.0, -10.0)];
    assert!(matches!(
        plan_sweep(&down, &up[..2], &params),
        Err(PlanningError::PathAlongNormal { .. })
    ));
}
