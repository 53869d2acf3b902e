//! A small RGB-D + IR scene renderer with ground truth: the synthetic camera of the tests and of the
//! digital twin (the twin renders its camera frames with it).
//!
//! A [`Scene`] is a phantom block ([`Phantom`]: flat or cylindrical top, the scenario's `[phantom]`), a red
//! line drawn on its top ([`DrawnLine`]: an xy polyline projected onto the surface, width varying
//! along it), passive markers ([`SphereMarker`]: retro-reflective 11.5 mm spheres on the surface),
//! simple occluders ([`Occluder`]: boxes and cylinders standing for the probe and the robot arm) and
//! an optional table under the block, all in the **object** frame, placed in front of the camera by
//! `camera_from_object`:
//!
//! ```text
//!   p_in_camera = scene.camera_from_object * p_in_object
//!   camera: x right, y down, z ahead (mm)      object: x along the block, z up, origin at the top centre
//! ```
//!
//! [`Renderer::render`] casts one ray per pixel through the (distorted) camera of a
//! [`CameraIntrinsics`] and returns what an Azure Kinect would deliver, all registered to colour:
//! - colour (RGB8): Lambertian skin with a headlight and a room light, a mild texture attached to the
//!   object, the ink line and the marker silhouettes anti-aliased by coverage, sensor noise;
//! - depth (u16 mm, z along the optical axis): Gaussian noise of a configurable SD, rounded to whole
//!   millimetres; no reading at grazing angles, on retro-reflective markers (and a halo around them),
//!   at random dropouts, and at most depth edges, where the rest become "flying pixels" between the
//!   two surfaces;
//! - infrared (u16): active-IR falloff with distance, skin dim, retro-reflectors near saturation.
//!
//! With it comes the [`GroundTruth`]: the true centre line of the drawn stroke (object and camera
//! frames, pixels, the surface normal, whether each point is hidden), the true marker centres and
//! the visible fraction. [`random`] draws randomised scenes (poses, curvatures, line shapes).
//! [`bmode`] draws B-mode frames with a known lumen for the vessel segmenter's tests and benchmark.
//! Everything is seeded (`rand_chacha`), so a seed gives the same frame on every machine.

pub mod bmode;
mod geometry;
pub mod random;
mod texture;

pub use geometry::{Entry, Phantom, SolidShape, intersect_sphere};
pub use texture::{skin_texture, value_noise};

use image::{Luma, Rgb, RgbImage};
use nalgebra::{Isometry3, Point2, Point3, Unit, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::camera::{CameraIntrinsics, RayTable};
use crate::images::{DepthImage, IrImage, RgbdFrame};
use crate::line::polyline;

/// Diameter of the passive marker spheres, mm (the paper's 11.5 mm).
pub const MARKER_DIAMETER_MM: f64 = 11.5;

/// A line drawn on the phantom's top with a marker pen.
#[derive(Debug, Clone, PartialEq)]
pub struct DrawnLine {
    /// The stroke's centre line in the object's xy plane, mm; the ink lies on the top surface above it.
    pub points_xy_mm: Vec<Point2<f64>>,
    /// Narrowest stroke width (measured in xy), mm.
    pub width_min_mm: f64,
    /// Widest stroke width, mm.
    pub width_max_mm: f64,
    /// Arc length over which the width goes from one extreme to the other and back, mm.
    pub width_period_mm: f64,
    /// Phase of the width variation, radians.
    pub width_phase_rad: f64,
    /// Ink colour.
    pub ink_rgb: [u8; 3],
}

impl DrawnLine {
    /// Stroke width at arc length `s_mm` from the first point (xy arc length).
    pub fn width_at(&self, s_mm: f64) -> f64 {
        let period = self.width_period_mm.max(1e-6);
        let wave = 0.5 + 0.5 * (std::f64::consts::TAU * s_mm / period + self.width_phase_rad).sin();
        self.width_min_mm + (self.width_max_mm - self.width_min_mm) * wave
    }

    /// Arc length of the xy centre line, mm.
    pub fn length_xy_mm(&self) -> f64 {
        polyline::length(&self.points_xy_mm)
    }
}

/// A passive marker sphere.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SphereMarker {
    /// Centre in the object frame, mm.
    pub centre_mm: Point3<f64>,
    /// Radius, mm.
    pub radius_mm: f64,
    /// Retro-reflective (bright in IR, no depth reading) or a plain sphere.
    pub retro_reflective: bool,
}

impl SphereMarker {
    /// A retro-reflective sphere of `radius_mm` resting on the phantom's top above `xy`.
    pub fn on_surface(phantom: &Phantom, xy: Point2<f64>, radius_mm: f64) -> Self {
        let contact = phantom.top_point(xy);
        Self {
            centre_mm: contact + phantom.top_normal(xy).into_inner() * radius_mm,
            radius_mm,
            retro_reflective: true,
        }
    }
}

/// A solid in front of the phantom: the probe, a robot link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Occluder {
    /// Placement of the solid's own frame in the object frame.
    pub object_from_solid: Isometry3<f64>,
    /// Its shape.
    pub shape: SolidShape,
    /// Colour.
    pub rgb: [u8; 3],
    /// Infrared albedo relative to skin (1 = as bright as skin).
    pub ir_albedo: f64,
}

/// The table under the phantom (the plane z = -H of the object frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Table {
    /// Colour.
    pub rgb: [u8; 3],
    /// Infrared albedo relative to skin.
    pub ir_albedo: f64,
}

/// Everything in front of the camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// The block.
    pub phantom: Phantom,
    /// Skin (gel) colour before shading.
    pub skin_rgb: [u8; 3],
    /// Strength of the skin texture (0.05 = ±2.5 % brightness).
    pub skin_texture_strength: f64,
    /// The drawn line, if any.
    pub line: Option<DrawnLine>,
    /// Marker spheres.
    pub markers: Vec<SphereMarker>,
    /// Occluders.
    pub occluders: Vec<Occluder>,
    /// The table, if any (else the background is empty: no depth, black).
    pub table: Option<Table>,
    /// Where the object is in front of the camera.
    pub camera_from_object: Isometry3<f64>,
    /// Seed of the skin texture (attached to the object, independent of the sensor noise).
    pub texture_seed: u64,
}

/// How the simulated sensor degrades the ideal images.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorModel {
    /// Standard deviation of the depth noise, mm (Kinect: 1-2 mm at 0.5-1 m).
    pub depth_noise_sd_mm: f64,
    /// No depth where |cos(surface normal, ray)| is below this (grazing angles).
    pub grazing_cos_min: f64,
    /// A depth step larger than this between neighbours is an edge, mm.
    pub edge_jump_mm: f64,
    /// Chance that an edge pixel has no reading (the others become flying pixels).
    pub edge_dropout_probability: f64,
    /// Fraction of pixels without a reading anywhere.
    pub random_dropout_fraction: f64,
    /// Retro-reflective markers give no depth reading (as on the Kinect).
    pub marker_depth_missing: bool,
    /// Width of the ring without depth around each retro-reflective marker, pixels.
    pub marker_depth_halo_px: f64,
    /// Standard deviation of the colour noise, grey levels.
    pub rgb_noise_sd: f64,
    /// Relative standard deviation of the IR noise.
    pub ir_noise_relative: f64,
    /// IR of skin facing the camera at 700 mm, counts.
    pub ir_skin_level: f64,
    /// IR of a retro-reflective marker at 700 mm, counts (saturates at 65535).
    pub ir_marker_level: f64,
}

impl SensorModel {
    /// Kinect-like defaults: 1.5 mm depth noise, holes on markers, at grazing angles and edges.
    pub fn azure_kinect() -> Self {
        Self {
            depth_noise_sd_mm: 1.5,
            grazing_cos_min: 0.17,
            edge_jump_mm: 15.0,
            edge_dropout_probability: 0.7,
            random_dropout_fraction: 0.003,
            marker_depth_missing: true,
            marker_depth_halo_px: 2.0,
            rgb_noise_sd: 1.5,
            ir_noise_relative: 0.03,
            ir_skin_level: 1800.0,
            ir_marker_level: 48_000.0,
        }
    }

    /// A perfect sensor: no noise, no holes (markers still give no depth if `marker_depth_missing`).
    pub fn ideal() -> Self {
        Self {
            depth_noise_sd_mm: 0.0,
            grazing_cos_min: 0.0,
            edge_jump_mm: f64::INFINITY,
            edge_dropout_probability: 0.0,
            random_dropout_fraction: 0.0,
            marker_depth_missing: false,
            marker_depth_halo_px: 0.0,
            rgb_noise_sd: 0.0,
            ir_noise_relative: 0.0,
            ..Self::azure_kinect()
        }
    }
}

/// The true state of a rendered scene.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruth {
    /// Centre line of the stroke on the surface, object frame, sampled every 0.5 mm of xy arc length.
    pub line_object_mm: Vec<Point3<f64>>,
    /// The same points in the camera frame.
    pub line_camera_mm: Vec<Point3<f64>>,
    /// Their pixels (through the distortion; may lie outside the image).
    pub line_pixels: Vec<Point2<f64>>,
    /// Whether each point is seen (in the image, nothing in front of it).
    pub line_visible: Vec<bool>,
    /// Outward surface normal at each point, camera frame.
    pub line_normals_camera: Vec<Unit<Vector3<f64>>>,
    /// Stroke width at each point, mm.
    pub line_width_mm: Vec<f64>,
    /// Fraction of the line's arc length that is seen.
    pub visible_fraction: f64,
    /// Marker centres, camera frame, in the scene's order.
    pub markers_camera_mm: Vec<Point3<f64>>,
    /// Their projected centres (`None` behind the camera).
    pub marker_pixels: Vec<Option<Point2<f64>>>,
}

/// One rendered frame and its ground truth.
#[derive(Debug, Clone)]
pub struct Rendered {
    /// The three images.
    pub frame: RgbdFrame,
    /// What is really there.
    pub truth: GroundTruth,
}

/// What a ray sees first.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Surface {
    PhantomTop,
    PhantomSide,
    Occluder(usize),
    Table,
}

/// A line index: the stroke's segments bucketed on an xy grid, so each pixel tests a handful.
struct LineIndex<'a> {
    line: &'a DrawnLine,
    arc_mm: Vec<f64>,
    origin: Point2<f64>,
    cell_mm: f64,
    columns: usize,
    rows: usize,
    cells: Vec<Vec<u32>>,
}

impl<'a> LineIndex<'a> {
    fn new(line: &'a DrawnLine) -> Option<Self> {
        if line.points_xy_mm.len() < 2 {
            return None;
        }
        let reach = 0.5 * line.width_max_mm.max(line.width_min_mm) + 4.0;
        let cell_mm = reach.max(2.0);
        let (mut lo, mut hi) = (line.points_xy_mm[0], line.points_xy_mm[0]);
        for p in &line.points_xy_mm {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        let origin = lo - Vector3::new(reach, reach, 0.0).xy();
        let columns = (((hi.x - lo.x) + 2.0 * reach) / cell_mm).ceil() as usize + 1;
        let rows = (((hi.y - lo.y) + 2.0 * reach) / cell_mm).ceil() as usize + 1;
        let mut cells = vec![Vec::new(); columns * rows];
        for (segment, w) in line.points_xy_mm.windows(2).enumerate() {
            let (a, b) = (w[0].inf(&w[1]), w[0].sup(&w[1]));
            let c0 = (((a.x - reach - origin.x) / cell_mm).floor().max(0.0)) as usize;
            let c1 = (((b.x + reach - origin.x) / cell_mm).floor() as usize).min(columns - 1);
            let r0 = (((a.y - reach - origin.y) / cell_mm).floor().max(0.0)) as usize;
            let r1 = (((b.y + reach - origin.y) / cell_mm).floor() as usize).min(rows - 1);
            for row in r0..=r1 {
                for column in c0..=c1 {
                    cells[row * columns + column].push(segment as u32);
                }
            }
        }
        Some(Self {
            line,
            arc_mm: polyline::arc_lengths(&line.points_xy_mm),
            origin,
            cell_mm,
            columns,
            rows,
            cells,
        })
    }

    /// Distance (xy, mm) from `p` to the centre line and the arc length there; `None` when far.
    fn nearest(&self, p: Point2<f64>) -> Option<(f64, f64)> {
        let column = ((p.x - self.origin.x) / self.cell_mm).floor();
        let row = ((p.y - self.origin.y) / self.cell_mm).floor();
        if column < 0.0 || row < 0.0 || column as usize >= self.columns || row as usize >= self.rows {
            return None;
        }
        let points = &self.line.points_xy_mm;
        let mut best: Option<(f64, f64)> = None;
        for &segment in &self.cells[row as usize * self.columns + column as usize] {
            let segment = segment as usize;
            let (a, b) = (points[segment], points[segment + 1]);
            let fraction = polyline::closest_on_segment(&p, &a, &b);
            let distance = (p - (a + (b - a) * fraction)).norm();
            if best.is_none_or(|(d, _)| distance < d) {
                let arc = self.arc_mm[segment] + fraction * (b - a).norm();
                best = Some((distance, arc));
            }
        }
        best
    }
}

/// Renders scenes through one camera (its undistorted rays are computed once).
#[derive(Debug, Clone)]
pub struct Renderer {
    camera: CameraIntrinsics,
    rays: RayTable,
}

/// A standard normal sample (Box-Muller).
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The colour, IR and depth of one pixel before noise.
#[derive(Debug, Clone, Copy)]
struct PixelSample {
    rgb: [f64; 3],
    ir: f64,
    depth_mm: f64,
    valid_depth: bool,
}

const LIGHT_AMBIENT: f64 = 0.3;
const LIGHT_HEADLAMP: f64 = 0.55;
const LIGHT_ROOM: f64 = 0.25;
const MARKER_RGB: [f64; 3] = [190.0, 190.0, 196.0];
const IR_REFERENCE_DISTANCE_MM: f64 = 700.0;

impl Renderer {
    /// A renderer for `camera` (validated by the caller).
    pub fn new(camera: CameraIntrinsics) -> Self {
        let rays = camera.ray_table();
        Self { camera, rays }
    }

    /// The camera.
    pub fn camera(&self) -> &CameraIntrinsics {
        &self.camera
    }

    /// Renders one frame; the same scene, sensor and seed give the same images.
    pub fn render(&self, scene: &Scene, sensor: &SensorModel, seed: u64) -> Rendered {
        let width = self.camera.width as usize;
        let height = self.camera.height as usize;
        let line_index = scene.line.as_ref().and_then(LineIndex::new);
        let object_from_camera = scene.camera_from_object.inverse();
        let samples: Vec<PixelSample> = (0..height)
            .into_par_iter()
            .flat_map_iter(|row| {
                let line_index = line_index.as_ref();
                (0..width).map(move |col| {
                    self.shade_pixel(scene, sensor, line_index, &object_from_camera, col, row)
                })
            })
            .collect();
        let frame = self.apply_sensor(&samples, sensor, seed);
        let truth = self.ground_truth(scene);
        Rendered { frame, truth }
    }

    fn shade_pixel(
        &self,
        scene: &Scene,
        sensor: &SensorModel,
        line_index: Option<&LineIndex<'_>>,
        object_from_camera: &Isometry3<f64>,
        col: usize,
        row: usize,
    ) -> PixelSample {
        let nothing = PixelSample {
            rgb: [0.0; 3],
            ir: 0.0,
            depth_mm: 0.0,
            valid_depth: false,
        };
        let Some(ray_camera) = self.rays.ray(col, row) else {
            return nothing;
        };
        let origin = Point3::from(object_from_camera.translation.vector);
        let direction = object_from_camera.transform_vector(&ray_camera);
        let unit_direction = direction.normalize();

        // The nearest opaque surface (everything but the markers).
        let mut nearest: Option<(Entry, Surface)> = scene.phantom.intersect(&origin, &direction).map(|e| {
            (
                e,
                if e.on_top {
                    Surface::PhantomTop
                } else {
                    Surface::PhantomSide
                },
            )
        });
        for (index, occluder) in scene.occluders.iter().enumerate() {
            if let Some(entry) = occluder
                .shape
                .intersect(&occluder.object_from_solid, &origin, &direction)
                && nearest.is_none_or(|(n, _)| entry.t < n.t)
            {
                nearest = Some((entry, Surface::Occluder(index)));
            }
        }
        if scene.table.is_some() && direction.z < 0.0 {
            let table_z = -scene.phantom.size_mm[2];
            let t = (table_z - origin.z) / direction.z;
            if t > 0.0 && nearest.is_none_or(|(n, _)| t < n.t) {
                nearest = Some((
                    Entry {
                        t,
                        normal: Vector3::z(),
                        on_top: false,
                    },
                    Surface::Table,
                ));
            }
        }

        let mut sample = nothing;
        let mut depth_t = f64::INFINITY;
        if let Some((entry, surface)) = nearest {
            let hit = origin + direction * entry.t;
            let cos_view = entry.normal.dot(&-unit_direction);
            let shade =
                LIGHT_AMBIENT + LIGHT_HEADLAMP * cos_view.max(0.0) + LIGHT_ROOM * entry.normal.z.max(0.0);
            let distance_mm = entry.t * ray_camera.norm();
            let falloff = (IR_REFERENCE_DISTANCE_MM / distance_mm).powi(2);
            let (base, ir_albedo) = match surface {
                Surface::PhantomTop | Surface::PhantomSide => {
                    let texture = 1.0 + scene.skin_texture_strength * skin_texture(&hit, scene.texture_seed);
                    let mut colour = scene.skin_rgb.map(|c| f64::from(c) * texture);
                    if surface == Surface::PhantomTop
                        && let (Some(index), Some(line)) = (line_index, scene.line.as_ref())
                        && let Some((distance, arc)) = index.nearest(hit.xy())
                    {
                        // Anti-aliasing: coverage of the pixel's footprint on the surface by the stroke.
                        let footprint_mm = entry.t / self.camera.mean_focal_px() / cos_view.abs().max(0.25);
                        let coverage =
                            ((0.5 * line.width_at(arc) - distance) / footprint_mm + 0.5).clamp(0.0, 1.0);
                        let ink = line.ink_rgb.map(|c| f64::from(c) * (0.5 + 0.5 * texture));
                        for k in 0..3 {
                            colour[k] = colour[k] * (1.0 - coverage) + ink[k] * coverage;
                        }
                    }
                    (colour, 1.0)
                }
                Surface::Occluder(index) => {
                    let occluder = &scene.occluders[index];
                    (occluder.rgb.map(f64::from), occluder.ir_albedo)
                }
                Surface::Table => {
                    let table = scene.table.expect("a table hit needs a table");
                    (table.rgb.map(f64::from), table.ir_albedo)
                }
            };
            sample.rgb = base.map(|c| c * shade);
            sample.ir = sensor.ir_skin_level * ir_albedo * cos_view.max(0.0) * falloff;
            sample.depth_mm = entry.t;
            sample.valid_depth = cos_view.abs() >= sensor.grazing_cos_min;
            depth_t = entry.t;
        }

        // Markers, blended by coverage over whatever is behind them.
        for marker in &scene.markers {
            let to_centre = marker.centre_mm - origin;
            let along = to_centre.dot(&unit_direction);
            if along <= 0.0 {
                continue;
            }
            let miss_mm = (to_centre - unit_direction * along).norm();
            let closest_t = along / ray_camera.norm();
            let footprint_mm = closest_t / self.camera.mean_focal_px();
            let halo_mm = sensor.marker_depth_halo_px * footprint_mm;
            if miss_mm > marker.radius_mm + halo_mm.max(footprint_mm) || closest_t >= depth_t {
                continue;
            }
            let coverage = ((marker.radius_mm - miss_mm) / footprint_mm + 0.5).clamp(0.0, 1.0);
            let entry = intersect_sphere(&origin, &direction, &marker.centre_mm, marker.radius_mm);
            let (t, normal) = entry.map_or((closest_t, -unit_direction), |e| (e.t, e.normal));
            let cos_view = normal.dot(&-unit_direction).max(0.0);
            let shade = LIGHT_AMBIENT + LIGHT_HEADLAMP * cos_view + LIGHT_ROOM * normal.z.max(0.0);
            let falloff = (IR_REFERENCE_DISTANCE_MM / (along)).powi(2);
            let marker_ir = if marker.retro_reflective {
                sensor.ir_marker_level * falloff * (0.85 + 0.15 * cos_view)
            } else {
                sensor.ir_skin_level * falloff * cos_view
            };
            for (channel, marker_channel) in sample.rgb.iter_mut().zip(MARKER_RGB) {
                *channel = *channel * (1.0 - coverage) + marker_channel * shade * coverage;
            }
            sample.ir = sample.ir * (1.0 - coverage) + marker_ir * coverage;
            if coverage >= 0.5 {
                sample.depth_mm = t;
                sample.valid_depth = !(marker.retro_reflective && sensor.marker_depth_missing);
            }
            if marker.retro_reflective && sensor.marker_depth_missing && miss_mm <= marker.radius_mm + halo_mm
            {
                sample.valid_depth = false;
            }
        }
        sample
    }

    fn apply_sensor(&self, samples: &[PixelSample], sensor: &SensorModel, seed: u64) -> RgbdFrame {
        let width = self.camera.width as usize;
        let height = self.camera.height as usize;
        let rows: Vec<(Vec<u8>, Vec<u16>, Vec<u16>)> = (0..height)
            .into_par_iter()
            .map(|row| {
                let mut rng =
                    ChaCha8Rng::seed_from_u64(seed ^ (row as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
                let mut rgb = Vec::with_capacity(width * 3);
                let mut depth = Vec::with_capacity(width);
                let mut ir = Vec::with_capacity(width);
                for col in 0..width {
                    let sample = samples[row * width + col];
                    for c in sample.rgb {
                        let noisy = c + sensor.rgb_noise_sd * gaussian(&mut rng);
                        rgb.push(noisy.round().clamp(0.0, 255.0) as u8);
                    }
                    let noisy_ir = sample.ir * (1.0 + sensor.ir_noise_relative * gaussian(&mut rng))
                        + 4.0 * gaussian(&mut rng).abs();
                    ir.push(noisy_ir.round().clamp(0.0, 65535.0) as u16);
                    depth.push(self.sensor_depth(samples, sensor, col, row, &mut rng));
                }
                (rgb, depth, ir)
            })
            .collect();
        let mut rgb = Vec::with_capacity(width * height * 3);
        let mut depth = Vec::with_capacity(width * height);
        let mut ir = Vec::with_capacity(width * height);
        for (r, d, i) in rows {
            rgb.extend(r);
            depth.extend(d);
            ir.extend(i);
        }
        let (w, h) = (self.camera.width, self.camera.height);
        RgbdFrame {
            rgb: RgbImage::from_raw(w, h, rgb).expect("3 bytes per pixel"),
            depth: DepthImage::from_raw(w, h, depth).expect("one depth per pixel"),
            ir: IrImage::from_raw(w, h, ir).expect("one IR value per pixel"),
        }
    }

    /// The depth reading of one pixel: holes, edges (dropouts or flying pixels), noise, rounding.
    fn sensor_depth(
        &self,
        samples: &[PixelSample],
        sensor: &SensorModel,
        col: usize,
        row: usize,
        rng: &mut ChaCha8Rng,
    ) -> u16 {
        let width = self.camera.width as usize;
        let height = self.camera.height as usize;
        let sample = samples[row * width + col];
        let dropout = rng.random::<f64>() < sensor.random_dropout_fraction;
        let noise = sensor.depth_noise_sd_mm * gaussian(rng);
        let edge_draw: f64 = rng.random();
        let mix: f64 = rng.random();
        if !sample.valid_depth || dropout || sample.depth_mm <= 0.0 {
            return 0;
        }
        let mut depth = sample.depth_mm;
        // The largest jump to a 4-neighbour: Kinect loses or mixes such pixels.
        let mut jump_to: Option<f64> = None;
        for (dc, dr) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
            let (c, r) = (col as i64 + dc, row as i64 + dr);
            if c < 0 || r < 0 || c as usize >= width || r as usize >= height {
                continue;
            }
            let neighbour = samples[r as usize * width + c as usize];
            let other = if neighbour.depth_mm > 0.0 {
                neighbour.depth_mm
            } else {
                f64::INFINITY
            };
            if (other - depth).abs() > sensor.edge_jump_mm
                && jump_to.is_none_or(|j| (other - depth).abs() > (j - depth).abs())
            {
                jump_to = Some(other);
            }
        }
        if let Some(other) = jump_to {
            if edge_draw < sensor.edge_dropout_probability || !other.is_finite() {
                return 0;
            }
            depth += (other - depth) * 0.5 * mix;
        }
        (depth + noise).round().clamp(1.0, 65535.0) as u16
    }

    /// The truth of a scene, independent of the sensor noise.
    pub fn ground_truth(&self, scene: &Scene) -> GroundTruth {
        let mut truth = GroundTruth {
            line_object_mm: Vec::new(),
            line_camera_mm: Vec::new(),
            line_pixels: Vec::new(),
            line_visible: Vec::new(),
            line_normals_camera: Vec::new(),
            line_width_mm: Vec::new(),
            visible_fraction: 0.0,
            markers_camera_mm: scene
                .markers
                .iter()
                .map(|m| scene.camera_from_object * m.centre_mm)
                .collect(),
            marker_pixels: Vec::new(),
        };
        truth.marker_pixels = truth
            .markers_camera_mm
            .iter()
            .map(|p| self.camera.project(p))
            .collect();
        let Some(line) = scene.line.as_ref() else {
            return truth;
        };
        let xy = polyline::resample(&line.points_xy_mm, 0.5);
        let arcs = polyline::arc_lengths(&xy);
        for (p, arc) in xy.iter().zip(&arcs) {
            let in_object = scene.phantom.top_point(*p);
            let in_camera = scene.camera_from_object * in_object;
            let normal =
                Unit::new_normalize(scene.camera_from_object * scene.phantom.top_normal(*p).into_inner());
            let pixel = self.camera.project(&in_camera);
            let visible =
                pixel.is_some_and(|px| self.camera.contains(px)) && scene_sees(scene, &in_camera, 0.3);
            truth.line_object_mm.push(in_object);
            truth.line_camera_mm.push(in_camera);
            truth
                .line_pixels
                .push(pixel.unwrap_or(Point2::new(f64::NAN, f64::NAN)));
            truth.line_visible.push(visible);
            truth.line_normals_camera.push(normal);
            truth.line_width_mm.push(line.width_at(*arc));
        }
        let total: f64 = xy.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
        let seen: f64 = xy
            .windows(2)
            .zip(truth.line_visible.windows(2))
            .filter(|(_, v)| v[0] && v[1])
            .map(|(w, _)| (w[1] - w[0]).norm())
            .sum();
        truth.visible_fraction = if total > 0.0 { seen / total } else { 0.0 };
        truth
    }
}

/// Whether the camera sees the camera-frame point `p`: nothing (phantom, occluder, marker) crosses the
/// ray more than `clearance_mm` (of depth) in front of it.
pub fn scene_sees(scene: &Scene, p: &Point3<f64>, clearance_mm: f64) -> bool {
    if p.z <= 0.0 {
        return false;
    }
    let object_from_camera = scene.camera_from_object.inverse();
    let origin = Point3::from(object_from_camera.translation.vector);
    let direction = object_from_camera.transform_vector(&(p.coords / p.z));
    let limit = p.z - clearance_mm;
    let blocked_by_phantom = scene
        .phantom
        .intersect(&origin, &direction)
        .is_some_and(|e| e.t < limit);
    let blocked_by_occluder = scene.occluders.iter().any(|o| {
        o.shape
            .intersect(&o.object_from_solid, &origin, &direction)
            .is_some_and(|e| e.t < limit)
    });
    let blocked_by_marker = scene.markers.iter().any(|m| {
        intersect_sphere(&origin, &direction, &m.centre_mm, m.radius_mm).is_some_and(|e| e.t < limit)
    });
    !(blocked_by_phantom || blocked_by_occluder || blocked_by_marker)
}

/// Writes a grey `Luma<u16>` image into an RGB preview (for debugging renders).
pub fn depth_preview(depth: &DepthImage, near_mm: f64, far_mm: f64) -> RgbImage {
    RgbImage::from_fn(depth.width(), depth.height(), |x, y| {
        let Luma([d]) = *depth.get_pixel(x, y);
        if d == 0 {
            return Rgb([255, 0, 255]);
        }
        let v = ((f64::from(d) - near_mm) / (far_mm - near_mm)).clamp(0.0, 1.0);
        let g = (255.0 * (1.0 - v)) as u8;
        Rgb([g, g, g])
    })
}
