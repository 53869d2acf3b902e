//! The simulated linear probe: B-mode frames of the phantom at the probe's true pose.
//!
//! ```text
//!   image (MF): column c = lateral (along the array, probe y), row r = depth (probe z)
//!   probe_from_image:  x_probe = s * k           (k = the image's z, so the map is invertible)
//!                      y_probe = s * (c - (columns - 1) / 2)
//!                      z_probe = s * (r + 1/2)    (row 0 is the first half pixel under the face)
//!   s = pixel_mm (0.25 mm by default: 150 x 200 pixels for 37.5 mm x 50 mm)
//! ```
//!
//! Each pixel samples the phantom at its object-frame point: the echogenicity (gel, vessel wall, dark
//! lumen, nothing outside the block) times the object-fixed speckle envelope, attenuated with depth,
//! log-compressed to u8. A column whose face point is not in contact with the gel (above the surface
//! by more than `contact_tolerance_mm`, or off the block) gets no signal. The tissue is not deformed in
//! the image: the probe sinks its indentation depth into a rigid gel. [`render_lumen_mask`] gives, with
//! the same sampling, the true lumen of the frame (the vessel segmenter's ground truth).
//!
//! Pixel size: 0.25 mm resolves a 3 mm vessel with 24 pixels across and keeps a frame at 30 k pixels,
//! about 5-10 ms to generate on one core; at 50 fps a whole sweep's frames cost seconds, and the
//! compounding of ~2000 frames stays small.

use nalgebra::{Isometry3, Matrix4, Point3, Vector3};
use rayon::prelude::*;

use marus_engine::GrayImage;

use super::phantom::SimPhantom;

/// Settings of the simulated probe.
#[derive(Debug, Clone, PartialEq)]
pub struct UltrasoundOptions {
    /// Pixel size, mm (square pixels).
    pub pixel_mm: f64,
    /// Width of the array, mm.
    pub width_mm: f64,
    /// Frame rate, Hz (must divide the world's step rate).
    pub frame_rate_hz: u32,
    /// Net round-trip attenuation left after time-gain compensation, dB per cm of depth.
    pub attenuation_db_per_cm: f64,
    /// Displayed dynamic range, dB.
    pub dynamic_range_db: f64,
    /// Amplitude (dB) shown as white, relative to gel of unit echogenicity.
    pub white_level_db: f64,
    /// A face point at most this far above the surface still couples (gel layer), mm.
    pub contact_tolerance_mm: f64,
    /// Frames waiting to be polled beyond this count are dropped (and counted).
    pub max_pending_frames: usize,
}

impl Default for UltrasoundOptions {
    fn default() -> Self {
        Self {
            pixel_mm: 0.25,
            width_mm: 37.5,
            frame_rate_hz: 50,
            attenuation_db_per_cm: 1.0,
            dynamic_range_db: 50.0,
            white_level_db: 24.0,
            contact_tolerance_mm: 0.2,
            max_pending_frames: 3000,
        }
    }
}

/// The pixel lattice of the B-mode image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BmodeGeometry {
    /// Columns (lateral).
    pub columns: u32,
    /// Rows (depth).
    pub rows: u32,
    /// Pixel size, mm.
    pub pixel_mm: f64,
}

impl BmodeGeometry {
    /// The lattice for a probe of `options.width_mm` imaging `depth_mm` deep.
    pub fn new(options: &UltrasoundOptions, depth_mm: f64) -> Self {
        Self {
            columns: ((options.width_mm / options.pixel_mm).round() as u32).max(1),
            rows: ((depth_mm / options.pixel_mm).round() as u32).max(1),
            pixel_mm: options.pixel_mm,
        }
    }

    /// Pixel `(column, row, k, 1)` to probe mm (see the module documentation).
    pub fn probe_from_image(&self) -> Matrix4<f64> {
        let s = self.pixel_mm;
        let lateral_offset = -0.5 * s * f64::from(self.columns - 1);
        #[rustfmt::skip]
        let m = Matrix4::new(
            0.0, 0.0, s,   0.0,
            s,   0.0, 0.0, lateral_offset,
            0.0, s,   0.0, 0.5 * s,
            0.0, 0.0, 0.0, 1.0,
        );
        m
    }

    /// The probe-frame point of a pixel centre.
    pub fn probe_point(&self, column: f64, row: f64) -> Point3<f64> {
        let s = self.pixel_mm;
        Point3::new(
            0.0,
            s * (column - 0.5 * f64::from(self.columns - 1)),
            s * (row + 0.5),
        )
    }
}

/// The face point (object frame) of each column of the probe at `object_from_probe`, `None` where
/// the column does not couple (above the surface by more than the tolerance, or off the block).
fn coupled_faces(
    phantom: &SimPhantom,
    object_from_probe: &Isometry3<f64>,
    geometry: &BmodeGeometry,
    options: &UltrasoundOptions,
) -> Vec<Option<Point3<f64>>> {
    (0..geometry.columns as usize)
        .map(|c| {
            let face = object_from_probe * geometry.probe_point(c as f64, -0.5);
            let coupled = phantom.over_footprint(&face)
                && face.z >= -phantom.shape.size_mm[2]
                && phantom.depth_below_top_mm(&face) >= -options.contact_tolerance_mm;
            coupled.then_some(face)
        })
        .collect()
}

/// A frame whose pixel in a coupled column is `value(object-frame point, depth mm)`, the point being
/// the column's face point moved `depth` along the beam; pixels of uncoupled columns are 0. The one
/// sampling of the frame that [`render_bmode`] and [`render_lumen_mask`] share, so that the mask is
/// the truth of exactly the pixels the B-mode image shows.
fn sample_frame(
    phantom: &SimPhantom,
    object_from_probe: &Isometry3<f64>,
    geometry: &BmodeGeometry,
    options: &UltrasoundOptions,
    value: impl Fn(&Point3<f64>, f64) -> u8 + Sync,
) -> GrayImage {
    let columns = geometry.columns as usize;
    let rows = geometry.rows as usize;
    let beam = object_from_probe.rotation * Vector3::z();
    let faces = coupled_faces(phantom, object_from_probe, geometry, options);
    let mut pixels = vec![0u8; columns * rows];
    if !faces.iter().all(Option::is_none) {
        pixels
            .par_chunks_mut(columns)
            .enumerate()
            .for_each(|(row, line)| {
                let depth_mm = geometry.pixel_mm * (row as f64 + 0.5);
                for (column, pixel) in line.iter_mut().enumerate() {
                    if let Some(face) = faces[column] {
                        *pixel = value(&(face + beam * depth_mm), depth_mm);
                    }
                }
            });
    }
    GrayImage::new(geometry.columns, geometry.rows, pixels).expect("columns * rows pixels")
}

/// The ground truth of the lumen in the frame [`render_bmode`] gives for the same pose: 255 where the
/// pixel's object-frame point (sampled as `render_bmode` samples it, in coupled columns only) lies
/// inside the block and inside a vessel's lumen, 0 elsewhere.
pub fn render_lumen_mask(
    phantom: &SimPhantom,
    object_from_probe: &Isometry3<f64>,
    geometry: &BmodeGeometry,
    options: &UltrasoundOptions,
) -> GrayImage {
    sample_frame(phantom, object_from_probe, geometry, options, |p, _| {
        let in_lumen = phantom.contains(p)
            && phantom
                .vessels
                .iter()
                .any(|vessel| vessel.distance_mm(p) < vessel.radius_mm);
        if in_lumen { 255 } else { 0 }
    })
}

/// One B-mode frame of `phantom` seen by a probe at `object_from_probe`.
pub fn render_bmode(
    phantom: &SimPhantom,
    object_from_probe: &Isometry3<f64>,
    geometry: &BmodeGeometry,
    options: &UltrasoundOptions,
) -> GrayImage {
    let db_per_mm = options.attenuation_db_per_cm / 10.0;
    let scale = 255.0 / options.dynamic_range_db;
    let floor_db = options.white_level_db - options.dynamic_range_db;
    sample_frame(phantom, object_from_probe, geometry, options, |p, depth_mm| {
        let echo = phantom.echogenicity(p);
        if echo <= 0.0 {
            return 0;
        }
        let amplitude = echo * phantom.speckle(p);
        let level_db = 20.0 * amplitude.max(1e-6).log10() - db_per_mm * depth_mm;
        ((level_db - floor_db) * scale).round().clamp(0.0, 255.0) as u8
    })
}
