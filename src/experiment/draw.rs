//! Drawing one trial's motion: a random translation or rotation of the paper's magnitudes, redrawn until
//! every marker and the drawn line stay in the camera's view and the top stays in the robot's workspace.

use marus_drivers::sim::scenario::MotionSpec;
use marus_drivers::sim::{Scenario, SimHandle, Snapshot};
use nalgebra::{Point2, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::{
    AXIS_CONE_DEG, DrawnMotion, ExperimentError, IMAGE_MARGIN_PX, MAX_DRAWS, MIN_MOTION_DURATION_S,
    MotionKind, ROTATION_SPEED_DEG_S, TRANSLATION_SPEED_MM_S, TrialSpec,
};

/// Whether every marker and the line stay in view, and the top in the workspace, along `motion`.
pub(super) fn keeps_scene_in_view(
    probe: &SimHandle,
    scenario: &Scenario,
    workspace: &marus_drivers::WorkspaceBox,
) -> bool {
    if scenario.validate(workspace).is_err() {
        return false;
    }
    let Some(motion) = scenario.object_motions().into_iter().next() else {
        return true;
    };
    let initial = scenario.base_from_object_initial();
    let line = probe.line_object_mm(10.0);
    probe.with_world(|world| {
        let camera = world.intrinsics().clone();
        let camera_from_base = world.base_from_camera().inverse();
        let (width, height) = (f64::from(camera.width), f64::from(camera.height));
        let inside = |px: Point2<f64>| {
            px.x >= IMAGE_MARGIN_PX
                && px.y >= IMAGE_MARGIN_PX
                && px.x <= width - 1.0 - IMAGE_MARGIN_PX
                && px.y <= height - 1.0 - IMAGE_MARGIN_PX
        };
        [0.0, 0.25, 0.5, 0.75, 1.0].iter().all(|&s| {
            let base_from_object = motion.apply(&initial, s);
            let snapshot = Snapshot {
                index: 0,
                time_s: world.time_s(),
                base_from_probe: world.base_from_probe(),
                base_from_object,
            };
            let camera_from_object = camera_from_base * base_from_object;
            world.markers_visible(&snapshot).iter().all(|&seen| seen)
                && line
                    .iter()
                    .all(|p| camera.project(&(camera_from_object * p)).is_some_and(inside))
        })
    })
}

/// A uniform unit vector within `cone_deg` of +z, either sense.
pub(super) fn axis_in_cone(rng: &mut ChaCha8Rng, cone_deg: f64) -> Vector3<f64> {
    let cos_min = cone_deg.to_radians().cos();
    let cos_polar: f64 = rng.random_range(cos_min..=1.0);
    let sin_polar = (1.0 - cos_polar * cos_polar).max(0.0).sqrt();
    let azimuth: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let axis = Vector3::new(sin_polar * azimuth.cos(), sin_polar * azimuth.sin(), cos_polar);
    if rng.random_bool(0.5) { axis } else { -axis }
}

/// Draws the trial's motion until one keeps the scene in view.
pub(super) fn draw_motion(
    rng: &mut ChaCha8Rng,
    probe: &SimHandle,
    scene: &Scenario,
    workspace: &marus_drivers::WorkspaceBox,
    spec: &TrialSpec,
) -> Result<(MotionSpec, DrawnMotion), ExperimentError> {
    let phantom = scene.phantom_shape();
    let [length, width, _] = scene.phantom.size_mm;
    for draws in 1..=MAX_DRAWS {
        let (motion, drawn) = match spec.kind {
            MotionKind::Translation => {
                let azimuth: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                let direction = Vector3::new(azimuth.cos(), azimuth.sin(), 0.0);
                let duration_s = (spec.magnitude / TRANSLATION_SPEED_MM_S).max(MIN_MOTION_DURATION_S);
                let motion = MotionSpec {
                    at_progress: 0.5,
                    translate_mm: (direction * spec.magnitude).into(),
                    rotate_axis: [0.0, 0.0, 1.0],
                    rotate_deg: 0.0,
                    about_mm: [0.0, 0.0, 0.0],
                    duration_s,
                };
                let drawn = DrawnMotion {
                    direction: direction.into(),
                    pivot_object_mm: None,
                    duration_s,
                    draws,
                };
                (motion, drawn)
            }
            MotionKind::Rotation => {
                let axis = axis_in_cone(rng, AXIS_CONE_DEG);
                let xy = Point2::new(
                    rng.random_range(-0.5 * length..=0.5 * length),
                    rng.random_range(-0.5 * width..=0.5 * width),
                );
                let pivot = phantom.top_point(xy);
                let duration_s = (spec.magnitude / ROTATION_SPEED_DEG_S).max(MIN_MOTION_DURATION_S);
                let motion = MotionSpec {
                    at_progress: 0.5,
                    translate_mm: [0.0, 0.0, 0.0],
                    rotate_axis: axis.into(),
                    rotate_deg: spec.magnitude,
                    about_mm: pivot.coords.into(),
                    duration_s,
                };
                let drawn = DrawnMotion {
                    direction: axis.into(),
                    pivot_object_mm: Some(pivot.coords.into()),
                    duration_s,
                    draws,
                };
                (motion, drawn)
            }
        };
        let mut candidate = scene.clone();
        candidate.motions = vec![motion.clone()];
        if keeps_scene_in_view(probe, &candidate, workspace) {
            return Ok((motion, drawn));
        }
    }
    Err(ExperimentError::NoMotionInView {
        kind: spec.kind.name(),
        magnitude: spec.magnitude,
        unit: spec.kind.unit(),
        draws: MAX_DRAWS,
    })
}
