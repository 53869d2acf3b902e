//! The vision stages measured on synthetic Azure Kinect frames with ground truth: random phantoms
//! (flat and curved tops), line shapes, camera poses, 1.5 mm depth noise with holes, with and without
//! the probe and a robot link hiding part of the line. Every test asserts errors in mm, pixels or
//! degrees; the numbers are printed (`cargo test -p marus-pipeline --test vision_stages -- --nocapture`).
//!
//! Nothing is tuned to these scenes: they are drawn from `SceneRanges` with fixed seeds, and the same
//! code is checked on other seeds by the CLI test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::OnceLock;

use marus_pipeline::CameraIntrinsics;
use marus_pipeline::depth::LiftMethod;
use marus_pipeline::line::ExtractionMethod;
use marus_pipeline::line::polyline::{self, ErrorStats};
use marus_pipeline::markers::{
    CentreMethod, MarkerParams, MarkerTracker, RejectReason, TrackerParams, detect_markers,
};
use marus_pipeline::normals::NormalMethod;
use marus_pipeline::synthetic::random::{SceneRanges, SweepScene, random_sweep_scene};
use marus_pipeline::synthetic::{Occluder, Rendered, Renderer, SensorModel, SolidShape, SphereMarker};
use marus_pipeline::vision::{DetectedPath, VisionParams, extract_sweep_path};
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const SCENES: u64 = 6;

struct Case {
    sweep: SweepScene,
    rendered: Rendered,
}

fn camera() -> CameraIntrinsics {
    CameraIntrinsics::azure_kinect_720p()
}

fn renderer() -> &'static Renderer {
    static RENDERER: OnceLock<Renderer> = OnceLock::new();
    RENDERER.get_or_init(|| Renderer::new(camera()))
}

/// Random scenes, alternately flat and curved tops, rendered once per test binary.
fn cases(occluded: bool) -> &'static [Case] {
    static CLEAR: OnceLock<Vec<Case>> = OnceLock::new();
    static HIDDEN: OnceLock<Vec<Case>> = OnceLock::new();
    let cell = if occluded { &HIDDEN } else { &CLEAR };
    cell.get_or_init(|| {
        (0..SCENES)
            .map(|k| {
                let seed = if occluded { 500 + k } else { 100 + k };
                let ranges = SceneRanges {
                    flat_top_probability: if k % 2 == 0 { 1.0 } else { 0.0 },
                    occluder_probability: if occluded { 1.0 } else { 0.0 },
                    ..SceneRanges::default()
                };
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let sweep = random_sweep_scene(&mut rng, &ranges, &camera());
                let rendered = renderer().render(&sweep.scene, &SensorModel::azure_kinect(), seed);
                Case { sweep, rendered }
            })
            .collect()
    })
}

fn params(line: ExtractionMethod, lift: LiftMethod, normals: NormalMethod) -> VisionParams {
    let mut params = VisionParams::default();
    params.line.method = line;
    params.lift.method = lift;
    params.normals.method = normals;
    if line == ExtractionMethod::Paper {
        // The paper's trajectory is the lifted pixels themselves.
        params.trajectory.smoothing_mm = 0.0;
    }
    params
}

fn improved() -> VisionParams {
    VisionParams::default()
}

fn paper() -> VisionParams {
    params(
        ExtractionMethod::Paper,
        LiftMethod::RawPixel,
        NormalMethod::PaperLeastSquares,
    )
}

/// Per-point 3D errors of a trajectory against the true centre line.
fn trajectory_errors(path: &DetectedPath, case: &Case) -> Vec<f64> {
    path.trajectory_camera_mm
        .iter()
        .map(|p| polyline::distance_to(p, &case.rendered.truth.line_camera_mm))
        .collect()
}

/// Fraction of the visible true centre line within 2 mm of the trajectory.
fn coverage(path: &DetectedPath, case: &Case) -> f64 {
    let truth = &case.rendered.truth;
    let visible: Vec<&Point3<f64>> = truth
        .line_camera_mm
        .iter()
        .zip(&truth.line_visible)
        .filter(|(_, v)| **v)
        .map(|(p, _)| p)
        .collect();
    let near = visible
        .iter()
        .filter(|p| polyline::distance_to(**p, &path.trajectory_camera_mm) <= 2.0)
        .count();
    near as f64 / visible.len().max(1) as f64
}

fn run(case: &Case, params: &VisionParams) -> DetectedPath {
    extract_sweep_path(&case.rendered.frame, &camera(), params).expect("the scene has a visible line")
}

#[test]
fn markers_centres_with_depth_noise_and_holes() {
    let mut errors = Vec::new();
    let mut median_errors = Vec::new();
    for (k, case) in cases(false).iter().chain(cases(true)).enumerate() {
        let frame = &case.rendered.frame;
        let found = detect_markers(&frame.ir, &frame.depth, &camera(), &MarkerParams::default());
        let truth = &case.rendered.truth.markers_camera_mm;
        assert_eq!(
            found.markers.len(),
            truth.len(),
            "every marker found, nothing else: {:?}",
            found.rejected
        );
        for m in &found.markers {
            let error = truth
                .iter()
                .map(|t| (t - m.centre()).norm())
                .fold(f64::INFINITY, f64::min);
            if error > 1.5 {
                println!(
                    "case {k}: marker at {:?} (r {:.1} px, {:?}): {error:.2} mm",
                    m.pixel, m.radius_px, m.centre_source
                );
            }
            errors.push(error);
        }
        let by_median = MarkerParams {
            centre_method: CentreMethod::RingMedian,
            ..MarkerParams::default()
        };
        for m in detect_markers(&frame.ir, &frame.depth, &camera(), &by_median).markers {
            median_errors.push(
                truth
                    .iter()
                    .map(|t| (t - m.centre()).norm())
                    .fold(f64::INFINITY, f64::min),
            );
        }
    }
    let plane = ErrorStats::of(errors);
    let median = ErrorStats::of(median_errors);
    println!("marker centre error, ring plane (default): {plane} mm; ring median: {median} mm");
    assert!(plane.mean < 0.8, "mean marker error {plane}");
    assert!(plane.max < 3.0, "worst marker error {plane}");
    assert!(
        plane.mean < median.mean,
        "the ring plane beats the ring median: {plane} vs {median}"
    );
}

#[test]
fn wrong_size_and_elongated_bright_blobs_are_rejected() {
    let case = &cases(false)[1];
    let mut scene = case.sweep.scene.clone();
    let phantom = scene.phantom;
    let line = scene.line.clone().expect("line");
    let anchor = line.points_xy_mm[line.points_xy_mm.len() / 3];
    let side = 0.5 * phantom.size_mm[1] - 12.0;
    let spot = |dx: f64| Point2::new(anchor.x + dx, if anchor.y > 0.0 { -side } else { side });
    // A 4 mm and a 25 mm retro-reflective sphere, and a retro-reflective tape strip.
    scene
        .markers
        .push(SphereMarker::on_surface(&phantom, spot(-40.0), 2.0));
    scene
        .markers
        .push(SphereMarker::on_surface(&phantom, spot(0.0), 12.5));
    let strip_at = phantom.top_point(spot(45.0));
    scene.occluders.push(Occluder {
        object_from_solid: Isometry3::translation(strip_at.x, strip_at.y, strip_at.z + 0.6),
        shape: SolidShape::Box {
            half_extents_mm: Vector3::new(22.0, 2.0, 0.5),
        },
        rgb: [200, 200, 200],
        ir_albedo: 30.0,
    });
    let rendered = renderer().render(&scene, &SensorModel::azure_kinect(), 9);
    let frame = &rendered.frame;
    let found = detect_markers(&frame.ir, &frame.depth, &camera(), &MarkerParams::default());
    let true_markers = &rendered.truth.markers_camera_mm[..case.sweep.scene.markers.len()];
    assert_eq!(
        found.markers.len(),
        true_markers.len(),
        "only the 11.5 mm spheres: {:?}",
        found.rejected
    );
    for m in &found.markers {
        let error = true_markers
            .iter()
            .map(|t| (t - m.centre()).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(error < 3.0, "a found marker is a true marker ({error} mm)");
    }
    let wrong_size = found
        .rejected
        .iter()
        .filter(|r| {
            matches!(
                r.reason,
                RejectReason::WrongSize { .. } | RejectReason::TooFewPixels { .. }
            )
        })
        .count();
    let not_round = found
        .rejected
        .iter()
        .filter(|r| matches!(r.reason, RejectReason::NotRound { .. }))
        .count();
    println!("rejected: {:?}", found.rejected);
    assert!(wrong_size >= 2, "both wrong-size spheres rejected for their size");
    assert!(not_round >= 1, "the strip rejected for its shape");
}

#[test]
fn marker_ids_stay_stable_while_the_object_moves() {
    let case = &cases(false)[3];
    let mut tracker = MarkerTracker::new(TrackerParams::default());
    // Drift 3 mm per frame (90 mm/s at 30 Hz) with a slow turn, then the patient moves: 50 mm and 15°
    // about the phantom's own vertical between two frames.
    let mut id_of_truth: Vec<Option<u32>> = vec![None; case.sweep.scene.markers.len()];
    let mut errors = Vec::new();
    for frame_index in 0..7u32 {
        let k = f64::from(frame_index);
        let before_from_after = if frame_index < 6 {
            Isometry3::from_parts(
                Translation3::new(3.0 * k, -k, 0.5 * k),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.004 * k),
            )
        } else {
            Isometry3::from_parts(
                Translation3::new(40.0, -30.0, 0.0),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 15f64.to_radians()),
            )
        };
        let mut scene = case.sweep.scene.clone();
        scene.camera_from_object *= before_from_after;
        let rendered = renderer().render(&scene, &SensorModel::azure_kinect(), 40 + u64::from(frame_index));
        let frame = &rendered.frame;
        let found = detect_markers(&frame.ir, &frame.depth, &camera(), &MarkerParams::default());
        let centres: Vec<Point3<f64>> = found
            .markers
            .iter()
            .map(marus_pipeline::markers::MarkerDetection::centre)
            .collect();
        let ids = tracker.update(&centres, k / 30.0);
        for (centre, id) in centres.iter().zip(&ids) {
            let (truth_index, error) = rendered
                .truth
                .markers_camera_mm
                .iter()
                .enumerate()
                .map(|(i, t)| (i, (t - centre).norm()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .expect("markers");
            errors.push(error);
            match id_of_truth[truth_index] {
                None => id_of_truth[truth_index] = Some(*id),
                Some(previous) => assert_eq!(
                    previous, *id,
                    "marker {truth_index} kept its id in frame {frame_index}"
                ),
            }
        }
    }
    let stats = ErrorStats::of(errors);
    println!("moving sequence: ids {id_of_truth:?}, centre error {stats} mm");
    assert!(id_of_truth.iter().all(Option::is_some));
    assert_eq!(
        tracker.tracks().len(),
        id_of_truth.len(),
        "no track was duplicated"
    );
    assert!(stats.mean < 0.8);
}

#[test]
fn line_and_trajectory_errors_on_flat_and_curved_tops_paper_vs_improved() {
    let mut report = Vec::new();
    let mut improved_scene_means = Vec::new();
    let mut paper_scene_means = Vec::new();
    let mut improved_all = Vec::new();
    let mut paper_all = Vec::new();
    for (k, case) in cases(false).iter().enumerate() {
        let truth = &case.rendered.truth;
        let shape = if case.sweep.scene.phantom.top_radius_mm.is_some() {
            "curved"
        } else {
            "flat"
        };
        let better = run(case, &improved());
        let faithful = run(case, &paper());
        let line_2d = polyline::distance_stats(&better.line.polyline(), &truth.line_pixels);
        let paper_2d = polyline::distance_stats(&faithful.line.polyline(), &truth.line_pixels);
        let better_3d = trajectory_errors(&better, case);
        let faithful_3d = trajectory_errors(&faithful, case);
        let (b, f) = (
            ErrorStats::of(better_3d.clone()),
            ErrorStats::of(faithful_3d.clone()),
        );
        let line = format!(
            "scene {k} ({shape}): 2D px improved {line_2d}, paper {paper_2d}; 3D mm improved {b}, paper {f}; coverage {:.3}, visible {:.3}",
            coverage(&better, case),
            better.line.visible_fraction
        );
        println!("{line}");
        report.push(line);
        assert!(
            line_2d.mean < 0.3 && line_2d.max < 2.5,
            "scene {k}: improved 2D error {line_2d}"
        );
        assert!(b.mean < 0.6 && b.max < 3.0, "scene {k}: improved 3D error {b}");
        assert!(
            coverage(&better, case) > 0.93,
            "scene {k}: the whole line is found"
        );
        assert!(
            (better.line.visible_fraction - 1.0).abs() < 0.05,
            "scene {k}: all of it visible"
        );
        improved_scene_means.push(b.mean);
        paper_scene_means.push(f.mean);
        improved_all.extend(better_3d);
        paper_all.extend(faithful_3d);
    }
    let improved_stats = ErrorStats::of(improved_all);
    let paper_stats = ErrorStats::of(paper_all);
    println!(
        "trajectory error over {SCENES} scenes (1.5 mm depth noise): improved {improved_stats} mm, paper-faithful {paper_stats} mm (paper reports 2.5 ± 1.8 mm computed)"
    );
    assert!(
        improved_stats.mean < 0.5 && improved_stats.sd < 0.6,
        "target under 1.5 mm: {improved_stats}"
    );
    assert!(
        improved_stats.mean * 2.0 < paper_stats.mean,
        "the robust lift and sub-pixel line at least halve the paper's error: {improved_stats} vs {paper_stats}"
    );
}

#[test]
fn raw_pixel_lift_versus_robust_lift_on_the_same_line() {
    let mut raw = Vec::new();
    let mut median = Vec::new();
    let mut plane = Vec::new();
    for case in cases(false).iter().chain(cases(true)) {
        for (lift, sink) in [
            (LiftMethod::RawPixel, &mut raw),
            (LiftMethod::WindowMedian, &mut median),
            (LiftMethod::LocalPlane, &mut plane),
        ] {
            let mut p = improved();
            p.lift.method = lift;
            sink.extend(trajectory_errors(&run(case, &p), case));
        }
    }
    let (raw, median, plane) = (ErrorStats::of(raw), ErrorStats::of(median), ErrorStats::of(plane));
    println!(
        "3D lift of the tracked line: raw pixel {raw} mm, window median {median} mm, local plane {plane} mm"
    );
    assert!(
        plane.mean < median.mean && plane.mean < raw.mean,
        "{plane} vs {median} vs {raw}"
    );
    assert!(
        plane.max < raw.max,
        "the robust lift has no wild points next to occluders"
    );
}

#[test]
fn occluded_line_gives_the_visible_part_and_its_fraction() {
    let mut errors = Vec::new();
    let mut fraction_errors = Vec::new();
    for (k, case) in cases(true).iter().enumerate() {
        let truth = &case.rendered.truth;
        let path = run(case, &improved());
        let e = trajectory_errors(&path, case);
        let stats = ErrorStats::of(e.clone());
        let fraction_error = path.line.visible_fraction - truth.visible_fraction;
        println!(
            "occluded scene {k}: visible fraction {:.3} (truth {:.3}), pieces {}, 3D error {stats} mm, coverage {:.3}",
            path.line.visible_fraction,
            truth.visible_fraction,
            path.line.pieces.len(),
            coverage(&path, case)
        );
        assert!(truth.visible_fraction < 0.97, "scene {k} really is occluded");
        assert!(
            fraction_error.abs() < 0.08,
            "scene {k}: visible fraction off by {fraction_error:.3}"
        );
        assert!(stats.mean < 0.8 && stats.max < 5.0, "scene {k}: {stats}");
        assert!(
            coverage(&path, case) > 0.85,
            "scene {k}: the visible part is found"
        );
        // The trajectory never runs over the occluder: every point is on the visible line.
        errors.extend(e);
        fraction_errors.push(fraction_error.abs());
    }
    let stats = ErrorStats::of(errors);
    let fractions = ErrorStats::of(fraction_errors);
    println!("occluded scenes: trajectory error {stats} mm, |visible fraction error| {fractions}");
    assert!(stats.mean < 0.6);
}

#[test]
fn normals_angular_error_paper_vs_robust() {
    let mut robust = Vec::new();
    let mut faithful = Vec::new();
    for case in cases(false).iter().chain(cases(true)) {
        let truth = &case.rendered.truth;
        let path = run(case, &improved());
        for (p, n) in path.trajectory_camera_mm.iter().zip(&path.normals_camera) {
            let c = polyline::closest(p, &truth.line_camera_mm).expect("truth");
            robust.push(n.angle(&truth.line_normals_camera[c.segment]).to_degrees());
        }
        // The paper's Eq. 5 on the same trajectory points.
        let mut paper_normals = improved();
        paper_normals.normals.method = NormalMethod::PaperLeastSquares;
        let path = run(case, &paper_normals);
        for (p, n) in path.trajectory_camera_mm.iter().zip(&path.normals_camera) {
            let c = polyline::closest(p, &truth.line_camera_mm).expect("truth");
            faithful.push(n.angle(&truth.line_normals_camera[c.segment]).to_degrees());
        }
    }
    let (robust, faithful) = (ErrorStats::of(robust), ErrorStats::of(faithful));
    println!("normal angular error: robust {robust} deg, paper Eq. 5 {faithful} deg");
    assert!(robust.mean < 2.0, "{robust}");
    assert!(robust.max < 15.0, "{robust}");
    assert!(
        faithful.max > 2.0 * robust.max,
        "Eq. 5 over the raw window breaks next to occluders: {faithful}"
    );
}
