//! The scenario file: the README's example, defaults, unknown keys, impossible scenes, frames.
#![allow(clippy::unwrap_used, missing_docs)]
// Parsed decimal literals and frame times on the 1/600 s lattice compare exactly.
#![allow(clippy::float_cmp)]

use marus_drivers::sim::Scenario;
use marus_drivers::sim::scenario::{MotionSpec, rotation_from_rpy_deg};
use nalgebra::{Point3, Vector3};

/// The README's scenario example, verbatim.
const ISSUE_EXAMPLE: &str = r"
[phantom]
size = [320.0, 110.0, 70.0]         # length (x), width (y), height; the block spans z in [-height, 0]
top_radius = 0.0                    # 0 = flat top, else a cylindrical top of this radius about x
speckle_seed = 3
[[phantom.vessels]]
centerline = [[-150.0, -5.0, -25.0], [0.0, 5.0, -30.0], [150.0, 0.0, -22.0]]
radius = 3.0
[line]                              # drawn on the top surface: xy polyline, projected onto the surface
points_xy = [[-140.0, -5.0], [-70.0, 8.0], [0.0, 0.0], [70.0, -8.0], [140.0, 4.0]]
width = [3.0, 6.0]                  # min, max
[markers]                           # on the surface; the first two are the line's end markers
points_xy = [[-155.0, -5.0], [155.0, 4.0], [-60.0, 40.0], [30.0, -42.0], [100.0, 38.0]]
[object]                            # initial pose of the object frame in the robot base frame
position = [600.0, 0.0, 150.0]
rpy = [0.0, 0.0, 0.0]
[camera]                            # camera pose in the robot base frame and its intrinsics
position = [600.0, 0.0, 800.0]
rpy = [180.0, 0.0, 90.0]
intrinsics = { width = 1280, height = 720, fx = 612.0, fy = 612.0, cx = 639.5, cy = 359.5 }
[sweep]
speed = 10.0                        # mm/s along the path
force = 5.0                         # N
image_depth = 50.0
[[motion]]                          # zero or more; each starts while the sweep runs
at_progress = 0.4                   # fraction of the planned path
translate = [0.0, 80.0, 0.0]        # in the base frame
rotate_axis = [0.0, 0.0, 1.0]
rotate_deg = 20.0
about = [0.0, 0.0, 0.0]             # rotation centre, in the object frame
duration_s = 2.0
[noise]
depth_sd = 1.0
marker_sd = [0.7, 1.5]              # across / along the camera axis
seed = 7
";

fn error_of(text: &str) -> String {
    Scenario::from_toml_str(text).unwrap_err().to_string()
}

#[test]
fn the_issue_example_parses_with_its_values() {
    let s = Scenario::from_toml_str(ISSUE_EXAMPLE).unwrap();
    assert_eq!(s.phantom.size_mm, [320.0, 110.0, 70.0]);
    assert_eq!(s.phantom.vessels.len(), 1);
    assert_eq!(s.phantom.vessels[0].centerline_mm[1], [0.0, 5.0, -30.0]);
    assert_eq!(s.line.points_xy_mm.len(), 5);
    assert_eq!(s.markers.points_xy_mm[4], [100.0, 38.0]);
    assert_eq!(s.camera.intrinsics.width, 1280);
    assert_eq!(s.camera.intrinsics.cy, 359.5);
    assert_eq!(s.motions.len(), 1);
    let m = &s.object_motions()[0];
    assert!((m.rotate_rad - 20f64.to_radians()).abs() < 1e-15);
    assert_eq!(m.translate_mm, Vector3::new(0.0, 80.0, 0.0));
    assert_eq!(s.noise.marker_sd_mm, [0.7, 1.5]);
}

#[test]
fn every_key_has_the_issue_example_as_default() {
    // The example without its (example-only) motion is exactly the defaults.
    let without_motion = ISSUE_EXAMPLE.split("[[motion]]").next().unwrap().to_string()
        + "[noise]\ndepth_sd = 1.0\nmarker_sd = [0.7, 1.5]\nseed = 7\n";
    assert_eq!(
        Scenario::from_toml_str(&without_motion).unwrap(),
        Scenario::default()
    );
    assert_eq!(Scenario::from_toml_str("").unwrap(), Scenario::default());
    assert!(Scenario::default().motions.is_empty());
    // A partial table keeps the other keys' defaults; a partial motion gets the motion defaults.
    let s =
        Scenario::from_toml_str("[sweep]\nspeed = 20.0\n[[motion]]\ntranslate = [0.0, 50.0, 0.0]\n").unwrap();
    assert_eq!(s.sweep.speed_mm_s, 20.0);
    assert_eq!(s.sweep.force_n, 5.0);
    assert_eq!(s.sweep.image_depth_mm, 50.0);
    assert_eq!(s.phantom, Scenario::default().phantom);
    assert_eq!(
        s.motions,
        vec![MotionSpec {
            translate_mm: [0.0, 50.0, 0.0],
            ..MotionSpec::default()
        }]
    );
    assert_eq!(s.motions[0].duration_s, 2.0);
    assert_eq!(s.motions[0].rotate_axis, [0.0, 0.0, 1.0]);
}

#[test]
fn an_unknown_key_is_named() {
    let message = error_of("[phantom]\ncolour = 3\n");
    assert!(message.contains("colour"), "{message}");
    assert!(
        message.contains("speckle_seed"),
        "lists the known keys: {message}"
    );
    let message = error_of("[camara]\nposition = [0.0, 0.0, 0.0]\n");
    assert!(message.contains("camara"), "{message}");
    let message = error_of("[[motion]]\nrotate = 3.0\n");
    assert!(
        message.contains("rotate") && message.contains("rotate_deg"),
        "{message}"
    );
    let message = error_of("[camera]\nintrinsics = { width = 640, k1 = 0.1 }\n");
    assert!(message.contains("k1"), "{message}");
}

#[test]
fn impossible_scenes_are_rejected_with_the_field_and_problem() {
    let cases: [(&str, &str, &str); 18] = [
        (
            "[line]\npoints_xy = [[-170.0, 0.0], [0.0, 0.0]]",
            "line.points_xy[0]",
            "off the top surface",
        ),
        (
            "[line]\npoints_xy = [[0.0, 0.0], [10.0, 54.0]]",
            "line.points_xy[1]",
            "off the top surface",
        ),
        (
            "[line]\npoints_xy = [[0.0, 0.0]]",
            "line.points_xy",
            "at least 2 points",
        ),
        ("[line]\nwidth = [-1.0, 3.0]", "line.width", "0 < min <= max"),
        (
            "[markers]\npoints_xy = [[-155.0, -5.0], [155.0, 4.0], [0.0, 60.0]]",
            "markers.points_xy[2]",
            "off the top surface",
        ),
        (
            "[markers]\npoints_xy = [[-155.0, -5.0], [155.0, 4.0], [-150.0, -2.0]]",
            "markers.points_xy[2]",
            "overlaps marker 0",
        ),
        (
            "[[phantom.vessels]]\ncenterline = [[-150.0, 0.0, -25.0], [150.0, 0.0, -68.0]]\nradius = 3.0",
            "phantom.vessels[0].centerline[1]",
            "leaves the block",
        ),
        (
            "[[phantom.vessels]]\ncenterline = [[-150.0, 0.0, -2.0], [150.0, 0.0, -30.0]]\nradius = 3.0",
            "phantom.vessels[0].centerline[0]",
            "below the top surface",
        ),
        (
            "[[phantom.vessels]]\ncenterline = [[-150.0, 0.0, -25.0], [150.0, 0.0, -25.0]]\nradius = 0.0",
            "phantom.vessels[0].radius",
            "positive",
        ),
        (
            "[phantom]\nsize = [320.0, -110.0, 70.0]",
            "phantom.size",
            "must be positive",
        ),
        (
            "[phantom]\ntop_radius = 40.0",
            "phantom.top_radius",
            "at least half the width",
        ),
        (
            "[phantom]\ntop_radius = -5.0",
            "phantom.top_radius",
            "0 (flat) or positive",
        ),
        (
            "[camera]\nrpy = [0.0, 0.0, 0.0]",
            "camera",
            "does not see the phantom",
        ),
        (
            "[camera]\nposition = [1400.0, 0.0, 800.0]",
            "camera",
            "outside the 1280x720 image",
        ),
        (
            "[camera]\nintrinsics = { fx = 0.0 }",
            "camera.intrinsics",
            "focal length",
        ),
        ("[sweep]\nforce = nan", "sweep.force", "finite"),
        (
            "[[motion]]\ntranslate = [0.0, 800.0, 0.0]",
            "motion[0]",
            "out of the robot workspace",
        ),
        (
            "[[motion]]\nrotate_deg = 10.0\nrotate_axis = [0.0, 0.0, 0.0]",
            "motion[0].rotate_axis",
            "non-zero axis",
        ),
    ];
    for (text, field, problem) in cases {
        let message = error_of(text);
        assert!(
            message.contains(&format!("`{field}`")) && message.contains(problem),
            "{text:?} gave {message:?}, expected `{field}` and {problem:?}"
        );
    }
    let more = [
        ("[[motion]]\nat_progress = 1.5", "motion[0].at_progress", "[0, 1]"),
        ("[[motion]]\nduration_s = 0.0", "motion[0].duration_s", "(0, 600]"),
        ("[noise]\nmarker_sd = [-0.7, 1.5]", "noise.marker_sd", "[0, 50]"),
        ("[sweep]\nspeed = 0.0", "sweep.speed", "(0, 150]"),
        (
            "[object]\nposition = [600.0, 0.0, inf]",
            "object.position",
            "finite",
        ),
        (
            "[object]\nposition = [2000.0, 0.0, 150.0]\n[camera]\nposition = [2000.0, 0.0, 800.0]",
            "object",
            "starts outside",
        ),
    ];
    for (text, field, problem) in more {
        let message = error_of(text);
        assert!(
            message.contains(&format!("`{field}`")) && message.contains(problem),
            "{text:?} gave {message:?}"
        );
    }
}

#[test]
fn a_bad_file_is_named_in_the_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, "[sweep]\nforce = -5.0\n").unwrap();
    let message = Scenario::from_file(&path).unwrap_err().to_string();
    assert!(
        message.contains("bad.toml") && message.contains("`sweep.force`"),
        "{message}"
    );
    let message = Scenario::from_file(&dir.path().join("missing.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        message.contains("missing.toml") && message.contains("cannot read"),
        "{message}"
    );
}

#[test]
fn rpy_is_rz_ry_rx_and_the_default_camera_looks_down_at_the_phantom() {
    let r = rotation_from_rpy_deg([10.0, 20.0, 30.0]);
    let expected = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), 30f64.to_radians())
        * nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), 20f64.to_radians())
        * nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), 10f64.to_radians());
    assert!((r.to_rotation_matrix().matrix() - expected.matrix()).norm() < 1e-12);

    let s = Scenario::default();
    let base_from_camera = s.base_from_camera();
    let axis = |v: Vector3<f64>| base_from_camera.rotation * v;
    assert!(
        (axis(Vector3::z()) - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12,
        "looks down"
    );
    assert!(
        (axis(Vector3::x()) - Vector3::y()).norm() < 1e-12,
        "image right = base +y"
    );
    assert!(
        (axis(Vector3::y()) - Vector3::x()).norm() < 1e-12,
        "image down = base +x"
    );
    // The object origin is straight below the camera: it projects onto the principal point.
    let camera_from_object = base_from_camera.inverse() * s.base_from_object_initial();
    let intrinsics = s.intrinsics();
    let origin = intrinsics
        .project(&(camera_from_object * Point3::origin()))
        .unwrap();
    assert!((origin.x - 639.5).abs() < 1e-9 && (origin.y - 359.5).abs() < 1e-9);
    assert!(((camera_from_object * Point3::origin()).z - 650.0).abs() < 1e-9);
    // The line's ends (x = -140 and 140) land 131.8 px above / below the centre.
    let end = intrinsics
        .project(&(camera_from_object * Point3::new(140.0, 4.0, 0.0)))
        .unwrap();
    assert!((end.y - (359.5 + 612.0 * 140.0 / 650.0)).abs() < 1e-9);
    assert!((end.x - (639.5 + 612.0 * 4.0 / 650.0)).abs() < 1e-9);
}

#[test]
fn the_builtin_demo_is_valid_and_round_trips() {
    let demo = Scenario::builtin_demo();
    demo.validate(&marus_drivers::sim::scenario::default_workspace())
        .unwrap();
    assert_eq!(demo.motions.len(), 1);
    assert!(demo.phantom.top_radius_mm > 0.0);
    let text = demo.to_toml_string();
    assert_eq!(Scenario::from_toml_str(&text).unwrap(), demo);
}

/// Found by the `scenario` fuzz target: a dotted key under a dotted header nested `[controller]` past the
/// TOML parser's recursion limit; the scenario was accepted, but its `to_toml_string` could not be read
/// back. Such a table is refused, naming the key; a scenario with settings in `[controller]` round trips.
#[test]
fn a_controller_table_nested_too_deep_is_refused_and_a_flat_one_round_trips() {
    let header = vec!["k"; 30].join(".");
    let key = vec!["k"; 60].join(".");
    let message = error_of(&format!("[controller.{header}]\n{key} = [0]\n"));
    assert!(
        message.contains("`controller`") && message.contains("levels deep"),
        "{message}"
    );
    assert!(error_of("[controller.a.b.c.d]\ne = 1\n").contains("levels deep"));

    let text = "[controller]\nlead_mm = 3.0\nholdback_s = 0.5\n";
    let scenario = Scenario::from_toml_str(text).unwrap();
    assert_eq!(
        Scenario::from_toml_str(&scenario.to_toml_string()).unwrap(),
        scenario
    );
}
