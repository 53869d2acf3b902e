//! Randomised sweep scenes: a phantom of random size and curvature, a wavy line of varying width
//! along it with a marker at each end, extra markers elsewhere on the top, optionally the probe and
//! a robot link over the line, seen from a random pose (distance, tilt, roll).
//!
//! Tests draw scenes from these ranges so that nothing is tuned to one image; the digital twin can
//! draw its phantom setups the same way.

use std::f64::consts::{PI, TAU};

use nalgebra::{Isometry3, Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::Rng;

use super::{DrawnLine, MARKER_DIAMETER_MM, Occluder, Phantom, Scene, SolidShape, SphereMarker, Table};
use crate::camera::CameraIntrinsics;

/// The ranges scenes are drawn from (each `(lo, hi)` is uniform).
#[derive(Debug, Clone, PartialEq)]
pub struct SceneRanges {
    /// Phantom length L, mm.
    pub length_mm: (f64, f64),
    /// Phantom width W, mm.
    pub width_mm: (f64, f64),
    /// Phantom height H, mm.
    pub height_mm: (f64, f64),
    /// Chance of a flat top (otherwise cylindrical).
    pub flat_top_probability: f64,
    /// Top radius as a multiple of W/2 (1 = half cylinder), for curved tops.
    pub top_radius_over_half_width: (f64, f64),
    /// Camera distance to the line's middle, mm.
    pub camera_distance_mm: (f64, f64),
    /// Angle between the viewing direction and the object's vertical, degrees.
    pub camera_tilt_deg: (f64, f64),
    /// Lateral amplitude of the line's waves, mm (capped by the phantom's width).
    pub line_amplitude_mm: (f64, f64),
    /// Wavelength of the line's waves, mm.
    pub line_wavelength_mm: (f64, f64),
    /// Fraction of the phantom's length the line spans.
    pub line_span_fraction: (f64, f64),
    /// Narrowest stroke width, mm.
    pub stroke_min_mm: (f64, f64),
    /// Widest stroke width, mm.
    pub stroke_max_mm: (f64, f64),
    /// Gap between a line end and its marker's surface, mm.
    pub end_marker_gap_mm: (f64, f64),
    /// Markers besides the two end markers.
    pub extra_markers: usize,
    /// Chance that the probe and a robot link stand over the line.
    pub occluder_probability: f64,
}

impl Default for SceneRanges {
    fn default() -> Self {
        Self {
            length_mm: (260.0, 380.0),
            width_mm: (90.0, 150.0),
            height_mm: (50.0, 100.0),
            flat_top_probability: 0.35,
            top_radius_over_half_width: (1.05, 2.5),
            camera_distance_mm: (500.0, 800.0),
            camera_tilt_deg: (0.0, 30.0),
            line_amplitude_mm: (0.0, 22.0),
            line_wavelength_mm: (90.0, 260.0),
            line_span_fraction: (0.55, 0.8),
            stroke_min_mm: (2.5, 4.0),
            stroke_max_mm: (4.5, 8.0),
            end_marker_gap_mm: (2.0, 6.0),
            extra_markers: 3,
            occluder_probability: 0.0,
        }
    }
}

/// A drawn scene with what the tests need to know about it.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepScene {
    /// The scene.
    pub scene: Scene,
    /// Indices (into `scene.markers`) of the markers at the line's first and last point.
    pub end_markers: [usize; 2],
    /// Whether the probe/arm occluders were placed.
    pub occluded: bool,
}

fn uniform(rng: &mut impl Rng, (lo, hi): (f64, f64)) -> f64 {
    if hi > lo { rng.random_range(lo..hi) } else { lo }
}

/// The pose of a camera at `eye` looking at `target` (object frame), rolled by `roll` about its axis.
pub fn camera_from_object_looking_at(eye: Point3<f64>, target: Point3<f64>, roll_rad: f64) -> Isometry3<f64> {
    let z = (target - eye).normalize();
    let helper = if z.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let x0 = helper.cross(&z).normalize();
    let y0 = z.cross(&x0);
    let (s, c) = roll_rad.sin_cos();
    let x = x0 * c + y0 * s;
    let y = z.cross(&x);
    let rotation = Rotation3::from_basis_unchecked(&[x, y, z]);
    let object_from_camera = Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&rotation),
    );
    object_from_camera.inverse()
}

/// Draws a scene whose line and markers are all in view of `camera` (retrying poses as needed).
pub fn random_sweep_scene(rng: &mut impl Rng, ranges: &SceneRanges, camera: &CameraIntrinsics) -> SweepScene {
    let radius = 0.5 * MARKER_DIAMETER_MM;
    loop {
        let length = uniform(rng, ranges.length_mm);
        let width = uniform(rng, ranges.width_mm);
        let height = uniform(rng, ranges.height_mm);
        let top_radius_mm = (rng.random::<f64>() >= ranges.flat_top_probability)
            .then(|| 0.5 * width * uniform(rng, ranges.top_radius_over_half_width));
        let phantom = Phantom {
            size_mm: [length, width, height],
            top_radius_mm,
        };

        // The line: along x, wavy in y, away from the long edges.
        let span = length * uniform(rng, ranges.line_span_fraction);
        let x0 = -0.5 * span + uniform(rng, (-0.1, 0.1)) * (length - span);
        let max_lateral = 0.5 * width - 15.0;
        let amplitude = uniform(rng, ranges.line_amplitude_mm).min(0.6 * max_lateral);
        let offset = uniform(rng, (-1.0, 1.0)) * (max_lateral - amplitude).max(0.0) * 0.5;
        let wavelength = uniform(rng, ranges.line_wavelength_mm);
        let phase = uniform(rng, (0.0, TAU));
        let second = uniform(rng, (0.0, 0.35));
        let steps = (span / 2.0).ceil() as usize;
        let points_xy_mm: Vec<Point2<f64>> = (0..=steps)
            .map(|i| {
                let x = x0 + span * i as f64 / steps as f64;
                let wave = (TAU * x / wavelength + phase).sin()
                    + second * (2.0 * TAU * x / wavelength + 2.0 * phase).sin();
                Point2::new(x, offset + amplitude * wave / (1.0 + second))
            })
            .collect();
        let stroke_min = uniform(rng, ranges.stroke_min_mm);
        let stroke_max = uniform(rng, ranges.stroke_max_mm).max(stroke_min);
        let red = rng.random_range(170..225u8);
        let line = DrawnLine {
            points_xy_mm: points_xy_mm.clone(),
            width_min_mm: stroke_min,
            width_max_mm: stroke_max,
            width_period_mm: uniform(rng, (40.0, 160.0)),
            width_phase_rad: uniform(rng, (0.0, TAU)),
            ink_rgb: [red, rng.random_range(15..50), rng.random_range(25..60)],
        };

        // End markers just beyond the line's ends, along its end tangents.
        let end_marker = |end: Point2<f64>, inward: Point2<f64>, gap: f64| {
            let outward = (end - inward).normalize();
            SphereMarker::on_surface(&phantom, end + outward * (radius + gap), radius)
        };
        let last = points_xy_mm.len() - 1;
        let mut markers = vec![
            end_marker(
                points_xy_mm[0],
                points_xy_mm[1],
                uniform(rng, ranges.end_marker_gap_mm),
            ),
            end_marker(
                points_xy_mm[last],
                points_xy_mm[last - 1],
                uniform(rng, ranges.end_marker_gap_mm),
            ),
        ];
        let mut attempts = 0;
        while markers.len() < 2 + ranges.extra_markers && attempts < 500 {
            attempts += 1;
            let xy = Point2::new(
                uniform(rng, (-0.5 * length + 10.0, 0.5 * length - 10.0)),
                uniform(rng, (-0.5 * width + 10.0, 0.5 * width - 10.0)),
            );
            let far_from_line = crate::line::polyline::distance_to(&xy, &points_xy_mm) > 20.0;
            let far_from_markers = markers
                .iter()
                .all(|m| (m.centre_mm.xy() - xy).norm() > 3.0 * MARKER_DIAMETER_MM);
            if far_from_line && far_from_markers {
                markers.push(SphereMarker::on_surface(&phantom, xy, radius));
            }
        }

        // The camera: above the line's middle, tilted and rolled at random.
        let middle = points_xy_mm[points_xy_mm.len() / 2];
        let target = phantom.top_point(middle)
            + Vector3::new(uniform(rng, (-15.0, 15.0)), uniform(rng, (-10.0, 10.0)), 0.0);
        let tilt = uniform(rng, ranges.camera_tilt_deg).to_radians();
        let azimuth = uniform(rng, (0.0, TAU));
        let distance = uniform(rng, ranges.camera_distance_mm);
        let eye = target
            + Vector3::new(tilt.sin() * azimuth.cos(), tilt.sin() * azimuth.sin(), tilt.cos()) * distance;
        let camera_from_object = camera_from_object_looking_at(eye, target, uniform(rng, (-PI, PI)));

        let occluded = rng.random::<f64>() < ranges.occluder_probability;
        let occluders = if occluded {
            probe_and_arm(rng, &phantom, &points_xy_mm)
        } else {
            Vec::new()
        };
        let scene = Scene {
            phantom,
            skin_rgb: [
                rng.random_range(205..240),
                rng.random_range(160..195),
                rng.random_range(135..170),
            ],
            skin_texture_strength: 0.05,
            line: Some(line),
            markers,
            occluders,
            table: Some(Table {
                rgb: [120, 118, 112],
                ir_albedo: 0.7,
            }),
            camera_from_object,
            texture_seed: rng.random(),
        };
        if in_view(&scene, camera) && (!occluded || occlusion_is_partial(&scene)) {
            return SweepScene {
                scene,
                end_markers: [0, 1],
                occluded,
            };
        }
    }
}

/// Whether the line and every marker project well inside the image.
fn in_view(scene: &Scene, camera: &CameraIntrinsics) -> bool {
    let margin = 40.0;
    let inside = |p: Point3<f64>| {
        camera.project(&(scene.camera_from_object * p)).is_some_and(|px| {
            px.x > margin
                && px.y > margin
                && px.x < f64::from(camera.width) - margin
                && px.y < f64::from(camera.height) - margin
        })
    };
    let line_ok = scene.line.as_ref().is_some_and(|line| {
        line.points_xy_mm
            .iter()
            .all(|xy| inside(scene.phantom.top_point(*xy)))
    });
    line_ok && scene.markers.iter().all(|m| inside(m.centre_mm))
}

/// With occluders: the markers stay visible and part of the line, not all of it, is hidden.
fn occlusion_is_partial(scene: &Scene) -> bool {
    let markers_seen = scene.markers.iter().all(|m| {
        super::scene_sees(
            scene,
            &(scene.camera_from_object * m.centre_mm),
            m.radius_mm + 0.5,
        )
    });
    let Some(line) = scene.line.as_ref() else {
        return false;
    };
    let hidden = line
        .points_xy_mm
        .iter()
        .filter(|xy| {
            !super::scene_sees(
                scene,
                &(scene.camera_from_object * scene.phantom.top_point(**xy)),
                0.3,
            )
        })
        .count();
    let fraction_hidden = hidden as f64 / line.points_xy_mm.len() as f64;
    markers_seen && fraction_hidden > 0.05 && fraction_hidden < 0.6
}

/// A probe (box) standing on the line at 30-70 % of its length, and a robot link (cylinder) above it.
pub fn probe_and_arm(rng: &mut impl Rng, phantom: &Phantom, line_xy: &[Point2<f64>]) -> Vec<Occluder> {
    let index = ((0.3 + 0.4 * rng.random::<f64>()) * (line_xy.len() - 1) as f64) as usize;
    let at = line_xy[index];
    let next = line_xy[(index + 1).min(line_xy.len() - 1)];
    let along = (next - at).try_normalize(1e-9).unwrap_or(Vector2::x());
    let contact = phantom.top_point(at);
    let normal = phantom.top_normal(at);
    // Probe: 40 x 24 mm footprint, 110 mm tall, long side across the line (as it sweeps).
    let half = Vector3::new(12.0, 20.0, 55.0);
    let yaw = along.y.atan2(along.x);
    let tilt =
        UnitQuaternion::rotation_between(&Vector3::z(), &normal).unwrap_or_else(UnitQuaternion::identity);
    let probe_rotation = tilt * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
    let probe_centre = contact + normal.into_inner() * (half.z + 0.5);
    let probe = Occluder {
        object_from_solid: Isometry3::from_parts(Translation3::from(probe_centre.coords), probe_rotation),
        shape: SolidShape::Box {
            half_extents_mm: half,
        },
        rgb: [
            rng.random_range(40..80),
            rng.random_range(50..90),
            rng.random_range(70..110),
        ],
        ir_albedo: 0.6,
    };
    // Robot link: a 35 mm radius cylinder rising from the probe's top, leaning 50-75° to one side
    // (the arm comes in from beside the phantom, not from the camera).
    let lean_azimuth = uniform(rng, (0.0, TAU));
    let lean_axis = nalgebra::Unit::new_normalize(Vector3::new(-lean_azimuth.sin(), lean_azimuth.cos(), 0.0));
    let lean = UnitQuaternion::from_axis_angle(&lean_axis, uniform(rng, (50f64, 75.0)).to_radians());
    let link_half_length = 120.0;
    let link_start = probe_centre + normal.into_inner() * half.z;
    let link_axis = lean * Vector3::z();
    let link_centre = link_start + link_axis * link_half_length;
    let link = Occluder {
        object_from_solid: Isometry3::from_parts(Translation3::from(link_centre.coords), lean),
        shape: SolidShape::Cylinder {
            radius_mm: 35.0,
            half_length_mm: link_half_length,
        },
        rgb: [215, 215, 220],
        ir_albedo: 1.2,
    };
    vec![probe, link]
}
