//! The paper's motion-compensation experiment (Sec. III-B) on synthetic data, paper vs robust
//! re-registration: translations of 50-200 mm and rotations of 10-40 degrees, five markers in random
//! layouts, Kinect-like marker noise (0.7 mm across / 1.5 mm along the viewing ray), and the
//! slipped-marker case.

use super::*;
use crate::calibration::tests::mean_sd;
use nalgebra::{Translation3, Unit, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

pub(crate) mod scenario {
    //! Random marker layouts and motions seen by a camera 800 mm above the object.
    use super::*;

    /// One experiment: markers and the sweep path in the camera frame before the motion, and the motion.
    #[allow(clippy::struct_field_names)]
    pub struct Experiment {
        /// Markers in the camera frame before the motion (exact), mm.
        pub markers_before: Vec<Point3<f64>>,
        /// The sweep path in the camera frame before the motion (exact), mm.
        pub path_before: Vec<Point3<f64>>,
        /// The true motion, camera frame.
        pub after_from_before: Isometry3<f64>,
    }

    /// A point of the object's top surface: flat, or a cylinder of `radius` about x.
    fn surface(x: f64, y: f64, radius: f64) -> Point3<f64> {
        if radius > 0.0 {
            Point3::new(x, y, (radius * radius - y * y).sqrt() - radius)
        } else {
            Point3::new(x, y, 0.0)
        }
    }

    /// Five markers: two end markers beyond the line's ends, three spread over the object (at
    /// least 40 mm apart); a zigzag line between the end markers; a camera 750-850 mm above,
    /// looking down, the object anywhere in a 200 x 100 mm area of the view with any yaw.
    pub fn random_layout(rng: &mut ChaCha8Rng) -> (Vec<Point3<f64>>, Vec<Point3<f64>>, Isometry3<f64>) {
        let radius = if rng.random_bool(0.5) {
            0.0
        } else {
            rng.random_range(120.0..250.0)
        };
        let half = rng.random_range(130.0..160.0);
        let mut xy: Vec<[f64; 2]> = vec![
            [-half - 12.0, rng.random_range(-6.0..6.0)],
            [half + 12.0, rng.random_range(-6.0..6.0)],
        ];
        while xy.len() < 5 {
            let c = [rng.random_range(-half..half), rng.random_range(-50.0..50.0)];
            if xy
                .iter()
                .all(|p| ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2)).sqrt() > 40.0)
            {
                xy.push(c);
            }
        }
        let markers: Vec<Point3<f64>> = xy.iter().map(|p| surface(p[0], p[1], radius)).collect();
        let vertices: Vec<[f64; 2]> = (0..=5)
            .map(|k| {
                let x = -half + 2.0 * half * f64::from(k) / 5.0;
                let y = if k == 0 || k == 5 {
                    0.0
                } else {
                    rng.random_range(-20.0..20.0)
                };
                [x, y]
            })
            .collect();
        let mut path = Vec::new();
        for w in vertices.windows(2) {
            for s in 0..25 {
                let t = f64::from(s) / 25.0;
                path.push(surface(
                    w[0][0] + (w[1][0] - w[0][0]) * t,
                    w[0][1] + (w[1][1] - w[0][1]) * t,
                    radius,
                ));
            }
        }
        let looking_down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.random_range(-3.2..3.2));
        let camera_from_object = Isometry3::from_parts(
            Translation3::new(
                rng.random_range(-100.0..100.0),
                rng.random_range(-50.0..50.0),
                rng.random_range(750.0..850.0),
            ),
            looking_down * yaw,
        );
        (markers, path, camera_from_object)
    }

    fn random_horizontal(rng: &mut ChaCha8Rng) -> Vector3<f64> {
        let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        Vector3::new(a.cos(), a.sin(), 0.0)
    }

    /// The paper's motion sets in the object frame: a translation of `distance_mm` in a random
    /// direction on the table, or a rotation of `angle_deg` about a random axis (within 60 degrees
    /// of vertical) through a random point of the object.
    pub fn motion(rng: &mut ChaCha8Rng, distance_mm: f64, angle_deg: f64) -> Isometry3<f64> {
        if angle_deg == 0.0 {
            return Isometry3::from_parts(
                Translation3::from(random_horizontal(rng) * distance_mm),
                UnitQuaternion::identity(),
            );
        }
        let axis = loop {
            let v = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(0.5..1.0),
            );
            if v.norm() <= 1.2 {
                break Unit::new_normalize(v);
            }
        };
        let pivot = Vector3::new(
            rng.random_range(-150.0..150.0),
            rng.random_range(-50.0..50.0),
            -20.0,
        );
        let rotation = UnitQuaternion::from_axis_angle(&axis, angle_deg.to_radians());
        Isometry3::from_parts(Translation3::from(pivot - rotation * pivot), rotation)
    }

    /// An experiment in the camera frame; `slip_mm > 0` moves marker `slipped` that far along the
    /// skin during the motion.
    pub fn experiment(
        rng: &mut ChaCha8Rng,
        distance_mm: f64,
        angle_deg: f64,
        slipped: Option<(usize, f64)>,
    ) -> (Experiment, Vec<Point3<f64>>) {
        let (markers, path, camera_from_object) = random_layout(rng);
        let motion_object = motion(rng, distance_mm, angle_deg);
        let after_from_before = camera_from_object * motion_object * camera_from_object.inverse();
        let mut markers_after_object: Vec<Point3<f64>> = markers.iter().map(|m| motion_object * m).collect();
        if let Some((index, slip_mm)) = slipped {
            markers_after_object[index] += motion_object.rotation * (random_horizontal(rng) * slip_mm);
        }
        let to_camera = |p: &Point3<f64>| camera_from_object * p;
        (
            Experiment {
                markers_before: markers.iter().map(to_camera).collect(),
                path_before: path.iter().map(to_camera).collect(),
                after_from_before,
            },
            markers_after_object.iter().map(to_camera).collect(),
        )
    }

    /// One noisy measurement of `p` (camera at the origin), averaged over `frames` frames.
    pub fn measure(rng: &mut ChaCha8Rng, p: &Point3<f64>, noise: &MarkerNoise, frames: usize) -> Point3<f64> {
        let ray = p.coords.normalize();
        let mut sum = Vector3::zeros();
        for _ in 0..frames {
            let g: Vector3<f64> = Vector3::from_fn(|_, _| StandardNormal.sample(rng));
            let across = g - ray * g.dot(&ray);
            let along: f64 = StandardNormal.sample(rng);
            sum += across * noise.across_sd_mm + ray * (along * noise.along_sd_mm);
        }
        p + sum / frames as f64
    }
}

use scenario::{experiment, measure};

#[derive(Default)]
struct Tally {
    path_error_mm: Vec<f64>,
    e_mc_mm: Vec<f64>,
    expected_mm: Vec<f64>,
    resumed: usize,
    detected: usize,
    false_exclusions: usize,
    wrongly_resumed: usize,
}

fn path_error(estimate: &Isometry3<f64>, truth: &Isometry3<f64>, path: &[Point3<f64>]) -> f64 {
    rms(&path
        .iter()
        .map(|p| (estimate * p - truth * p).norm())
        .collect::<Vec<_>>())
}

/// Runs `trials` experiments per motion level with `frames` averaged frames; `slip` slips one
/// random marker by 8-20 mm.
fn run(
    params: &RegistrationParams,
    frames: usize,
    rotation: bool,
    slip: bool,
    seed: u64,
    trials: usize,
) -> Tally {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = MarkerNoise::default();
    let mut tally = Tally::default();
    let mut params = params.clone();
    params.noise_before.frames_averaged = frames;
    params.noise_after.frames_averaged = frames;
    for level in 1..=4 {
        for _ in 0..trials {
            let (distance, angle) = if rotation {
                (0.0, 10.0 * f64::from(level))
            } else {
                (50.0 * f64::from(level), 0.0)
            };
            let slipped = slip.then(|| (rng.random_range(0..5), rng.random_range(8.0..20.0)));
            let (exp, after_true) = experiment(&mut rng, distance, angle, slipped);
            let before: Vec<Point3<f64>> = exp
                .markers_before
                .iter()
                .map(|p| measure(&mut rng, p, &noise, frames))
                .collect();
            let after: Vec<Point3<f64>> = after_true
                .iter()
                .map(|p| measure(&mut rng, p, &noise, frames))
                .collect();
            let result =
                register_markers(&before, &after, Some(&exp.path_before), &params).expect("registration");
            let error = path_error(
                &result.after_from_before,
                &exp.after_from_before,
                &exp.path_before,
            );
            tally.path_error_mm.push(error);
            tally.e_mc_mm.push(result.e_mc_mm);
            tally.expected_mm.push(result.expected_path_error_mm);
            if result.decision == Decision::Resume {
                tally.resumed += 1;
                if error > 5.0 {
                    tally.wrongly_resumed += 1;
                }
            }
            match slipped {
                Some((index, _)) if result.excluded_markers == [index] => tally.detected += 1,
                None if !result.excluded_markers.is_empty() => tally.false_exclusions += 1,
                _ => {}
            }
        }
    }
    tally
}

fn report(name: &str, t: &Tally) {
    let (pm, ps) = mean_sd(&t.path_error_mm);
    let (em, es) = mean_sd(&t.e_mc_mm);
    let (xm, _) = mean_sd(&t.expected_mm);
    eprintln!(
        "{name}: path error {pm:.2} +- {ps:.2} mm, e_mc {em:.2} +- {es:.2} mm, expected path error {xm:.2} mm, \
         resumed {}/{}, resumed with > 5 mm path error {}, slipped marker excluded {}, false exclusions {}",
        t.resumed,
        t.path_error_mm.len(),
        t.wrongly_resumed,
        t.detected,
        t.false_exclusions
    );
}

#[test]
fn motion_compensation_paper_vs_robust() {
    let trials = 50;
    for rotation in [false, true] {
        let set = if rotation {
            "rotation 10-40 deg"
        } else {
            "translation 50-200 mm"
        };
        let paper = run(&RegistrationParams::paper(), 1, rotation, false, 7, trials);
        let robust_1 = run(&RegistrationParams::default(), 1, rotation, false, 7, trials);
        let robust_30 = run(&RegistrationParams::default(), 30, rotation, false, 7, trials);
        report(&format!("{set}, paper, 1 frame"), &paper);
        report(&format!("{set}, robust, 1 frame"), &robust_1);
        report(&format!("{set}, robust, 30 frames"), &robust_30);
        let (paper_path, _) = mean_sd(&paper.path_error_mm);
        let (robust_1_path, _) = mean_sd(&robust_1.path_error_mm);
        let (robust_path, robust_sd) = mean_sd(&robust_30.path_error_mm);
        let (expected, _) = mean_sd(&robust_30.expected_mm);
        // The target: under 1.5 mm on the sweep path.
        assert!(robust_path + robust_sd < 1.5, "{robust_path} +- {robust_sd}");
        // All markers, weighted: better than the paper's 4-marker fit on the same single frames.
        assert!(
            robust_1_path < 0.9 * paper_path,
            "{robust_1_path} vs {paper_path}"
        );
        // The predicted path error matches the actual one within a factor 1.5.
        assert!(
            expected / robust_path > 0.67 && expected / robust_path < 1.5,
            "{expected} vs {robust_path}"
        );
        assert!(robust_30.false_exclusions <= 2, "{}", robust_30.false_exclusions);
        assert_eq!(robust_30.resumed, 4 * trials);
    }
}

#[test]
fn slipped_marker_is_detected_and_excluded() {
    let trials = 50;
    let paper = run(&RegistrationParams::paper(), 1, true, true, 9, trials);
    let robust_1 = run(&RegistrationParams::default(), 1, true, true, 9, trials);
    let robust_30 = run(&RegistrationParams::default(), 30, true, true, 9, trials);
    report("slipped 8-20 mm, rotation, paper, 1 frame", &paper);
    report("slipped 8-20 mm, rotation, robust, 1 frame", &robust_1);
    report("slipped 8-20 mm, rotation, robust, 30 frames", &robust_30);
    let total = 4 * trials;
    let (paper_path, _) = mean_sd(&paper.path_error_mm);
    let (robust_path, robust_sd) = mean_sd(&robust_30.path_error_mm);
    // The paper puts the slipped marker into its fit 4 times in 5; often its check marker still
    // passes and it resumes on a path more than 5 mm off.
    assert!(paper.wrongly_resumed > total / 8, "{}", paper.wrongly_resumed);
    assert!(
        robust_30.detected as f64 >= 0.98 * total as f64,
        "{}",
        robust_30.detected
    );
    assert!(
        robust_1.detected as f64 >= 0.85 * total as f64,
        "{}",
        robust_1.detected
    );
    assert!(robust_30.wrongly_resumed == 0);
    assert!(
        robust_path + robust_sd < 1.5 && robust_path < 0.3 * paper_path,
        "{robust_path} vs {paper_path}"
    );
}

#[test]
fn deformation_is_an_abort() {
    // Two markers moved independently by 15 mm: no single outlier explains it.
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut aborted = 0;
    for _ in 0..40 {
        let (exp, mut after) = experiment(&mut rng, 100.0, 0.0, None);
        after[2] += Vector3::new(15.0, 0.0, 0.0);
        after[4] += Vector3::new(0.0, -15.0, 0.0);
        let result =
            register_markers(&exp.markers_before, &after, None, &RegistrationParams::default()).expect("fit");
        if result.decision == Decision::Abort {
            aborted += 1;
        }
    }
    assert!(aborted >= 38, "{aborted}");
}

#[test]
fn resume_plan_maps_the_remaining_poses() {
    let poses: Vec<Isometry3<f64>> = (0..10)
        .map(|i| Isometry3::translation(f64::from(i) * 2.0, 0.0, 0.0))
        .collect();
    let arcs: Vec<f64> = (0..10).map(|i| f64::from(i) * 2.0).collect();
    let motion = Isometry3::new(Vector3::new(0.0, 50.0, 0.0), Vector3::new(0.0, 0.0, 0.5));
    let plan = resume_plan(&poses, &arcs, 7.3, &motion);
    assert_eq!(plan.resume_index, 3);
    assert!((plan.resume_arc_mm - 6.0).abs() < 1e-12);
    assert_eq!(plan.poses.len(), 7);
    let expected = motion * Point3::new(6.0, 0.0, 0.0);
    assert!((Point3::from(plan.poses[0].translation.vector) - expected).norm() < 1e-9);
}

#[test]
fn bad_marker_sets_are_errors() {
    let p = |x: f64, y: f64, z: f64| Point3::new(x, y, z);
    let params = RegistrationParams::default();
    let three = [p(0.0, 0.0, 800.0), p(100.0, 0.0, 800.0), p(0.0, 100.0, 800.0)];
    assert!(matches!(
        register_markers(&three, &three, None, &params),
        Err(RegistrationError::Markers(RigidFitError::TooFewPoints {
            found: 3,
            needed: 4
        }))
    ));
    let line = [
        p(0.0, 0.0, 800.0),
        p(50.0, 0.0, 800.0),
        p(100.0, 0.0, 800.0),
        p(150.0, 0.0, 800.0),
    ];
    assert!(matches!(
        register_markers(&line, &line, None, &params),
        Err(RegistrationError::Markers(RigidFitError::Collinear { .. }))
    ));
    let four = [
        p(0.0, 0.0, 800.0),
        p(100.0, 0.0, 800.0),
        p(0.0, 100.0, 800.0),
        p(100.0, 100.0, 790.0),
    ];
    let mut nan = four;
    nan[3].x = f64::NAN;
    assert!(matches!(
        register_markers(&four, &nan, None, &params),
        Err(RegistrationError::Markers(RigidFitError::NonFinite {
            index: 3,
            ..
        }))
    ));
    assert!(matches!(
        register_markers(&four, &four[..3], None, &params),
        Err(RegistrationError::Markers(RigidFitError::CountMismatch { .. }))
    ));
    // Three on a line plus one: only the off-line marker's own check is impossible.
    let t_shape = [
        p(0.0, 0.0, 800.0),
        p(50.0, 0.0, 800.0),
        p(100.0, 0.0, 800.0),
        p(50.0, 60.0, 800.0),
    ];
    let result = register_markers(&t_shape, &t_shape, None, &params).expect("three checks remain");
    assert_eq!(result.unchecked_markers, vec![3]);
    let path = [p(f64::INFINITY, 0.0, 0.0)];
    assert!(matches!(
        register_markers(&four, &four, Some(&path), &params),
        Err(RegistrationError::NonFinitePath { index: 0 })
    ));
}
