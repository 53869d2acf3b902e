//! The vessel of a sweep: each compounded B-mode frame's lumen segmented as it arrives
//! ([`marus_pipeline::vessel::LumenSegmenter`]) and its mask compounded with the frame's own pose and
//! segment correction into a label volume on the live volume's grid ([`LiveLabels`]; `vessel.mha`: per
//! voxel the fraction of the frames that saw lumen there, 0-255), and the vessel model from it: the
//! closed surface, and the centre line with the radius along it.
//!
//! ```text
//!   frame --segment--> mask (0/255) --same pose, same correction, order-free MEAN--> label volume
//!   label volume --isosurface(127.5)--> surface mesh (vessel.vtk / vessel.stl, reference mm = LPS)
//!   label volume + guide (the probe's path, object frame)
//!       --cross-sections perpendicular to the guide--> first centre line
//!       --cross-sections every step along it, perpendicular to it (smoothed)--> centre line,
//!         radius = sqrt(area / pi)
//! ```
//!
//! A section samples the label trilinearly on a disc; lumen is where it is at least half (127.5). Of the
//! lumen in a disc, the connected region nearest the previous section's centre is the vessel (another
//! vessel crossing the disc is left out). The second pass cuts perpendicular to the vessel itself, so an
//! oblique vessel's elliptic section does not inflate its radius.

use marus_engine::compound::{
    Accumulation, CompoundConfig, CompoundError, CompoundJob, Compounder, CompounderOptions, Compounding,
    GeometrySpec, compound_job,
};
use marus_engine::{GrayImage, SegmentId, TrackedFrame, Volume, VolumeGeometry};
use marus_pipeline::vessel::{FrameSegmenter, LumenSegmenter, SegmentError, SegmenterParams};
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Vector3};
use serde::Serialize;

use crate::report::metrics::sample;

/// Which segmenter finds the lumen in each frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub enum SegmenterChoice {
    /// The classical segmenter with its default parameters (no model).
    #[default]
    Classical,
    /// A learned model (a U-Net) in an ONNX file, whose contract (input size, scaling, output) is
    /// documented with `marus_pipeline::vessel::OnnxSegmenter`; needs marus built with the `onnx`
    /// feature.
    Model(PathBuf),
}

impl SegmenterChoice {
    /// The model at `path` when there is one (`--model`, `run.segmenter_model`), else the classical one.
    pub fn from_model(path: Option<&Path>) -> Self {
        path.map_or(Self::Classical, |p| Self::Model(p.to_path_buf()))
    }
}

/// Why the vessel's labels could not be made.
#[derive(Debug, thiserror::Error)]
pub enum VesselError {
    /// The segmenter could not be loaded or could not segment a frame.
    #[error(transparent)]
    Segment(#[from] SegmentError),
    /// The masks could not be compounded.
    #[error(transparent)]
    Compound(#[from] CompoundError),
    /// A model was given to a marus built without the learned segmenter.
    #[error(
        "the segmentation model {0}: this marus was built without the learned segmenter (rebuild with `--features onnx`)"
    )]
    OnnxNotBuilt(PathBuf),
}

/// Segments frames one after the other, as they arrive: the classical segmenter is made for the first
/// frame's pixel size, a learned one is loaded at once (so a bad model file fails before the first
/// frame); either forgets the previous lumen where a new segment of the sweep starts (after a halt the
/// vessel is elsewhere in the image). Counts what it found and the time it took.
pub struct FrameLabeller {
    segmenter: Option<FrameSegmenter>,
    segment: Option<SegmentId>,
    frames: usize,
    confidence_sum: f64,
    lumen_frames: usize,
    seconds: f64,
}

impl FrameLabeller {
    /// A labeller with the chosen segmenter; a model is loaded and checked here.
    pub fn new(choice: &SegmenterChoice) -> Result<Self, VesselError> {
        let segmenter = match choice {
            SegmenterChoice::Classical => None,
            #[cfg(feature = "onnx")]
            SegmenterChoice::Model(path) => {
                Some(FrameSegmenter::from(marus_pipeline::vessel::OnnxSegmenter::load(
                    path,
                    &marus_pipeline::vessel::OnnxSpec::default(),
                )?))
            }
            #[cfg(not(feature = "onnx"))]
            SegmenterChoice::Model(path) => return Err(VesselError::OnnxNotBuilt(path.clone())),
        };
        Ok(Self {
            segmenter,
            segment: None,
            frames: 0,
            confidence_sum: 0.0,
            lumen_frames: 0,
            seconds: 0.0,
        })
    }

    /// The lumen mask of `frame` (255 = lumen, same size as its image). An invalid frame, or one whose
    /// pose gives no pixel size, gets an empty mask and is not counted.
    pub fn label(&mut self, frame: &TrackedFrame) -> Result<GrayImage, VesselError> {
        let started = std::time::Instant::now();
        if self.segment != Some(frame.segment) {
            self.segment = Some(frame.segment);
            if let Some(s) = self.segmenter.as_mut() {
                s.reset();
            }
        }
        if self.segmenter.is_none() && frame.valid {
            // A frame the compounder would refuse gives no segmenter: it gets an empty mask.
            self.segmenter = LumenSegmenter::new(SegmenterParams::default(), pixel_mm(frame))
                .ok()
                .map(FrameSegmenter::from);
        }
        let mask = match self.segmenter.as_mut() {
            Some(s) if frame.valid => {
                let found = s.segment(&frame.image)?;
                self.frames += 1;
                self.confidence_sum += found.confidence;
                if found.area_px > 0 {
                    self.lumen_frames += 1;
                }
                found.mask
            }
            _ => GrayImage::filled(frame.image.width(), frame.image.height(), 0)
                .map_err(|source| CompoundError::BadFrame { index: 0, source })?,
        };
        self.seconds += started.elapsed().as_secs_f64();
        Ok(mask)
    }

    /// What the segmentation saw so far.
    pub fn summary(&self) -> SegmentationSummary {
        let n = self.frames.max(1) as f64;
        SegmentationSummary {
            frames: self.frames,
            frames_with_lumen: self.lumen_frames,
            mean_confidence: self.confidence_sum / n,
            ms_per_frame: self.seconds * 1e3 / n,
        }
    }
}

/// The label volume compounded live next to the grey one: the same frames, poses, corrections and grid.
pub struct LiveLabels {
    labeller: FrameLabeller,
    compounder: Compounder,
    masks: Vec<GrayImage>,
}

/// What the segmentation saw.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SegmentationSummary {
    /// Frames segmented (every valid one given).
    pub frames: usize,
    /// Of those, the frames where a lumen was found.
    pub frames_with_lumen: usize,
    /// Mean confidence over the segmented frames (0-1).
    pub mean_confidence: f64,
    /// Segmentation time per frame, ms.
    pub ms_per_frame: f64,
}

/// The label volume of a run, with the masks in frame order (for the uncompensated label volume).
#[derive(Debug, Clone)]
pub struct RunLabels {
    /// The compensated label volume, on the live volume's grid.
    pub volume: Volume,
    /// Each compounded frame's mask, in the order of the run's frames.
    pub masks: Vec<GrayImage>,
    /// What the segmentation saw.
    pub summary: SegmentationSummary,
}

/// The size of a pixel in mm along the image's columns and rows, from the frame's pose.
fn pixel_mm(frame: &TrackedFrame) -> [f64; 2] {
    let m = &frame.reference_from_image;
    [
        m.fixed_view::<3, 1>(0, 0).norm(),
        m.fixed_view::<3, 1>(0, 1).norm(),
    ]
}

/// The compounding of label masks: the grey volume's method, hole filling and frame selection, MEAN in
/// the order-free accumulation, so that a voxel holds exactly the fraction of its frames' masks that
/// cover it (0-255).
fn label_config(grey: &CompoundConfig) -> CompoundConfig {
    CompoundConfig {
        compounding: Compounding::Mean,
        accumulation: Accumulation::OrderFree,
        ..grey.clone()
    }
}

impl LiveLabels {
    /// A label volume on `geometry` (the live volume's), compounding as [`label_config`] of the grey
    /// volume's `config`, with `options`, the masks from the `segmenter` chosen.
    pub fn new(
        geometry: VolumeGeometry,
        config: &CompoundConfig,
        options: CompounderOptions,
        segmenter: &SegmenterChoice,
    ) -> Result<Self, VesselError> {
        Ok(Self {
            labeller: FrameLabeller::new(segmenter)?,
            compounder: Compounder::new(geometry, label_config(config), options)?,
            masks: Vec::new(),
        })
    }

    /// Applies a segment correction (as to the grey volume).
    pub fn correct(&mut self, segment: SegmentId, reference_from_segment: Isometry3<f64>) {
        self.compounder
            .set_segment_correction(segment, reference_from_segment);
    }

    /// Segments `frame` and compounds its mask.
    pub fn add(&mut self, frame: &TrackedFrame) -> Result<(), VesselError> {
        let mask = self.labeller.label(frame).map_err(|e| match e {
            VesselError::Compound(CompoundError::BadFrame { source, .. }) => CompoundError::BadFrame {
                index: self.masks.len(),
                source,
            }
            .into(),
            other => other,
        })?;
        let masked = frame.with_image(mask);
        self.compounder.add_frame(&masked)?;
        self.masks.push(masked.image);
        Ok(())
    }

    /// The label volume and the masks.
    pub fn finish(mut self) -> Result<RunLabels, CompoundError> {
        Ok(RunLabels {
            volume: self.compounder.snapshot()?,
            masks: self.masks,
            summary: self.labeller.summary(),
        })
    }
}

/// The label volume of recorded `frames` whose masks are `masks` (one per frame, in order; 0-255 lumen
/// probability), on `geometry` (the grey volume's, so the two align voxel for voxel), compounding as
/// [`label_config`] of the grey volume's `config`. The frames' poses are used as they are: a marus
/// recording's already carry their segment's correction.
pub fn compound_labels(
    frames: &[TrackedFrame],
    masks: Vec<GrayImage>,
    geometry: &VolumeGeometry,
    config: &CompoundConfig,
    options: &CompounderOptions,
) -> Result<Volume, CompoundError> {
    let masked: Vec<TrackedFrame> = frames
        .iter()
        .zip(masks)
        .map(|(frame, mask)| frame.with_image(mask))
        .collect();
    let config = label_config(config);
    let spec = GeometrySpec::Explicit(geometry.clone());
    let job = CompoundJob::new(&config, &spec, options);
    Ok(compound_job(&masked[..], &job, |_, _| {})?.volume)
}

/// `labels` thresholded at half (>= 128): 1 in the lumen, 0 elsewhere (a label map for 3D Slicer).
pub fn thresholded(labels: &Volume) -> Volume {
    Volume {
        geometry: labels.geometry.clone(),
        voxels: labels.voxels.iter().map(|&v| u8::from(v >= 128)).collect(),
    }
}

/// One point of the centre line.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CenterlinePoint {
    /// Arc length along the centre line from its first point, mm.
    pub s_mm: f64,
    /// The lumen's centroid, reference mm.
    pub point_mm: [f64; 3],
    /// Radius of the circle of the lumen's area, mm.
    pub radius_mm: f64,
}

/// The centre line with its radius (`vessel.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VesselModel {
    /// The points, in order along the vessel.
    pub centerline: Vec<CenterlinePoint>,
    /// Length of the centre line, mm.
    pub length_mm: f64,
    /// Mean radius, mm.
    pub mean_radius_mm: f64,
    /// Largest distance between the centre points of neighbouring sections, mm (a break shows as a
    /// jump).
    pub max_jump_mm: f64,
    /// Stretches of the guide without lumen between two with it (the vessel missing there).
    pub gaps: usize,
}

/// A step of the first centre line this far sideways (across the vessel's direction) is a break.
const BREAK_SIDESTEP_MM: f64 = 2.0;

/// Settings of [`vessel_model`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelSettings {
    /// Spacing of the sections, mm.
    pub step_mm: f64,
    /// First pass: radius of the disc sampled around the guide (the vessel lies within the image depth
    /// of the probe's path), mm.
    pub search_radius_mm: f64,
    /// First pass: sampling step inside a section, mm.
    pub search_pixel_mm: f64,
    /// Second pass: radius of the disc around the first centre line, mm.
    pub refine_radius_mm: f64,
    /// Second pass: sampling step inside a section, mm.
    pub pixel_mm: f64,
    /// Sections with less lumen than a circle of this radius are not part of the vessel, mm.
    pub min_radius_mm: f64,
}

impl Default for ModelSettings {
    fn default() -> Self {
        Self {
            step_mm: 1.0,
            search_radius_mm: 40.0,
            search_pixel_mm: 0.5,
            refine_radius_mm: 10.0,
            pixel_mm: 0.2,
            min_radius_mm: 0.5,
        }
    }
}

/// One pass: the disc of the sections and its sampling step, mm.
#[derive(Debug, Clone, Copy)]
struct Disc {
    radius_mm: f64,
    pixel_mm: f64,
    /// Less lumen than this is not a section of the vessel.
    min_area_mm2: f64,
}

/// Lumen found in one section: centroid and area.
struct Section {
    centroid: Point3<f64>,
    area_mm2: f64,
}

/// A unit vector perpendicular to `t`, and the third one of the frame.
fn plane_axes(t: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let u = t
        .cross(&Vector3::z())
        .try_normalize(1e-9)
        .unwrap_or_else(|| t.cross(&Vector3::y()).normalize());
    (u, t.cross(&u))
}

/// The lumen in the disc through `centre` perpendicular to `tangent`: the connected lumen region nearest
/// `near` (on a square sampling grid, 4-connected).
fn section(
    labels: &Volume,
    centre: &Point3<f64>,
    tangent: &Vector3<f64>,
    near: &Point3<f64>,
    settings: &Disc,
) -> Option<Section> {
    let (u, v) = plane_axes(tangent);
    let steps = (settings.radius_mm / settings.pixel_mm).ceil() as i64;
    let side = (2 * steps + 1) as usize;
    let r2 = settings.radius_mm * settings.radius_mm;
    let at = |i: i64, j: i64| {
        let (a, b) = (i as f64 * settings.pixel_mm, j as f64 * settings.pixel_mm);
        (a * a + b * b <= r2).then(|| centre + u * a + v * b)
    };
    let mut lumen = vec![false; side * side];
    let mut seed: Option<(usize, f64)> = None;
    for j in -steps..=steps {
        for i in -steps..=steps {
            let Some(p) = at(i, j) else { continue };
            if sample(labels, &p).is_some_and(|value| value >= 127.5) {
                let cell = (j + steps) as usize * side + (i + steps) as usize;
                lumen[cell] = true;
                let d = (p - near).norm();
                if seed.is_none_or(|(_, best)| d < best) {
                    seed = Some((cell, d));
                }
            }
        }
    }
    let (seed, _) = seed?;
    let mut region = vec![false; side * side];
    region[seed] = true;
    let mut stack = vec![seed];
    let (mut count, mut sum) = (0usize, Vector3::zeros());
    while let Some(cell) = stack.pop() {
        let (ci, cj) = ((cell % side) as i64 - steps, (cell / side) as i64 - steps);
        count += 1;
        sum += centre.coords + u * (ci as f64 * settings.pixel_mm) + v * (cj as f64 * settings.pixel_mm);
        for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
            let (ni, nj) = (ci + di, cj + dj);
            if ni.abs() > steps || nj.abs() > steps {
                continue;
            }
            let next = (nj + steps) as usize * side + (ni + steps) as usize;
            if lumen[next] && !region[next] {
                region[next] = true;
                stack.push(next);
            }
        }
    }
    let area_mm2 = count as f64 * settings.pixel_mm * settings.pixel_mm;
    (area_mm2 >= settings.min_area_mm2).then(|| Section {
        centroid: Point3::from(sum / count as f64),
        area_mm2,
    })
}

/// Points every `step` mm along a polyline, with the polyline's tangent there.
fn resample(line: &[Point3<f64>], step: f64) -> Vec<(Point3<f64>, Vector3<f64>)> {
    let mut out = Vec::new();
    let mut next = 0.0;
    let mut s_base = 0.0;
    for w in line.windows(2) {
        let d = w[1] - w[0];
        let length = d.norm();
        if length <= 1e-9 {
            continue;
        }
        let tangent = d / length;
        while next <= s_base + length {
            out.push((w[0] + tangent * (next - s_base), tangent));
            next += step;
        }
        s_base += length;
    }
    out
}

/// Sections every `step_mm` along `line`, where they hold lumen.
fn sections_along(labels: &Volume, line: &[Point3<f64>], step_mm: f64, disc: &Disc) -> Vec<Section> {
    let mut found = Vec::new();
    let mut near: Option<Point3<f64>> = None;
    for (centre, tangent) in resample(line, step_mm) {
        let look_near = near.unwrap_or(centre);
        if let Some(s) = section(labels, &centre, &tangent, &look_near, disc) {
            near = Some(s.centroid);
            found.push(s);
        }
    }
    found
}

/// Moving average over `half` points on each side (the ends use what they have).
fn smoothed(points: &[Point3<f64>], half: usize) -> Vec<Point3<f64>> {
    (0..points.len())
        .map(|i| {
            let lo = i.saturating_sub(half);
            let hi = (i + half + 1).min(points.len());
            Point3::from(points[lo..hi].iter().map(|p| p.coords).sum::<Vector3<f64>>() / (hi - lo) as f64)
        })
        .collect()
}

/// The vessel's centre line and radius in `labels`, found along `guide` (see the module docs); `None`
/// when fewer than two sections hold lumen.
pub fn vessel_model(labels: &Volume, guide: &[Point3<f64>], settings: &ModelSettings) -> Option<VesselModel> {
    let search = Disc {
        radius_mm: settings.search_radius_mm,
        pixel_mm: settings.search_pixel_mm,
        min_area_mm2: std::f64::consts::PI * settings.min_radius_mm * settings.min_radius_mm,
    };
    let refine = Disc {
        radius_mm: settings.refine_radius_mm,
        pixel_mm: settings.pixel_mm,
        min_area_mm2: std::f64::consts::PI * settings.min_radius_mm * settings.min_radius_mm,
    };
    let first: Vec<Point3<f64>> = sections_along(labels, guide, settings.step_mm, &search)
        .into_iter()
        .map(|s| s.centroid)
        .collect();
    if first.len() < 2 {
        return None;
    }
    // Again, every step along the first centre line and perpendicular to it: where the guide curves,
    // its sections fan out at depth and their centroids lie unevenly apart. The tangent is the smoothed
    // line's (the sections' own noise kept out of it). The line is cut where it steps sideways (a
    // break: the vessel's parts do not meet), and each piece is resampled on its own, so that a break
    // stays a jump instead of being bridged by sections through both parts.
    let line = smoothed(&first, 3);
    let direction =
        |k: usize| (line[(k + 1).min(line.len() - 1)] - line[k.saturating_sub(1)]).try_normalize(1e-9);
    let mut pieces: Vec<Vec<(Point3<f64>, Vector3<f64>)>> = vec![vec![]];
    for k in 0..first.len() {
        if k > 0
            && let Some(t) = direction(k - 1)
        {
            let step = first[k] - first[k - 1];
            if (step - t * step.dot(&t)).norm() > BREAK_SIDESTEP_MM
                && let Some(last) = pieces.last()
                && !last.is_empty()
            {
                pieces.push(Vec::new());
            }
        }
        if let (Some(t), Some(piece)) = (direction(k), pieces.last_mut()) {
            piece.push((first[k], t));
        }
    }
    let mut sections: Vec<(usize, Section)> = Vec::new();
    let mut index = 0;
    for piece in pieces.iter().filter(|p| p.len() >= 2) {
        let points: Vec<Point3<f64>> = piece.iter().map(|(p, _)| *p).collect();
        for (p, _) in resample(&points, settings.step_mm) {
            let tangent = piece
                .iter()
                .min_by(|a, b| (a.0 - p).norm().total_cmp(&(b.0 - p).norm()))
                .map(|(_, t)| *t)?;
            if let Some(s) = section(labels, &p, &tangent, &p, &refine) {
                sections.push((index, s));
            }
            index += 1;
        }
    }
    if sections.len() < 2 {
        return None;
    }
    let mut centerline = Vec::with_capacity(sections.len());
    let mut s_mm = 0.0;
    let mut max_jump_mm: f64 = 0.0;
    let mut gaps = 0;
    for (k, (index, s)) in sections.iter().enumerate() {
        if k > 0 {
            let (previous_index, previous) = &sections[k - 1];
            let jump = (s.centroid - previous.centroid).norm();
            s_mm += jump;
            // Continuity between neighbouring sections; a stretch without lumen is counted apart.
            if *index == previous_index + 1 {
                max_jump_mm = max_jump_mm.max(jump);
            } else {
                gaps += 1;
            }
        }
        centerline.push(CenterlinePoint {
            s_mm,
            point_mm: [s.centroid.x, s.centroid.y, s.centroid.z],
            radius_mm: (s.area_mm2 / std::f64::consts::PI).sqrt(),
        });
    }
    let mean_radius_mm = centerline.iter().map(|p| p.radius_mm).sum::<f64>() / centerline.len() as f64;
    Some(VesselModel {
        length_mm: s_mm,
        mean_radius_mm,
        max_jump_mm,
        gaps,
        centerline,
    })
}

/// A label volume against the true lumen (the twin's vessel: within `radius_mm` of `centerline`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LabelAgreement {
    /// Dice of the thresholded label (>= 128) and the true lumen, over the voxels the sweep imaged.
    pub dice: f64,
    /// Mean distance of the model's centre points from the true centre line, mm.
    pub centerline_error_mm: f64,
    /// Largest such distance, mm.
    pub max_centerline_error_mm: f64,
    /// Model mean radius minus the true radius, mm.
    pub radius_error_mm: f64,
}

/// Compares `labels` (and its `model`) with the true vessel; `imaged[i] > 0` marks the voxels the sweep
/// reached (the compounder's coverage), so the truth outside the sweep does not count.
pub fn label_agreement(
    labels: &Volume,
    imaged: &[u16],
    model: &VesselModel,
    centerline: &[Point3<f64>],
    radius_mm: f64,
) -> LabelAgreement {
    let g = &labels.geometry;
    let [nx, ny, nz] = g.dims;
    let (mut both, mut label_only, mut truth_only) = (0u64, 0u64, 0u64);
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let index = g.index(i, j, k);
                if imaged.get(index).is_none_or(|c| *c == 0) {
                    continue;
                }
                let p = Point3::from(g.voxel_centre_mm(f64::from(i), f64::from(j), f64::from(k)));
                let truth = marus_pipeline::line::polyline::distance_to(&p, centerline) < radius_mm;
                let label = labels.voxels[index] >= 128;
                match (label, truth) {
                    (true, true) => both += 1,
                    (true, false) => label_only += 1,
                    (false, true) => truth_only += 1,
                    (false, false) => {}
                }
            }
        }
    }
    let dice = if both + label_only + truth_only == 0 {
        0.0
    } else {
        2.0 * both as f64 / (2 * both + label_only + truth_only) as f64
    };
    let distances: Vec<f64> = model
        .centerline
        .iter()
        .map(|c| marus_pipeline::line::polyline::distance_to(&Point3::from(c.point_mm), centerline))
        .collect();
    let n = distances.len().max(1) as f64;
    LabelAgreement {
        dice,
        centerline_error_mm: distances.iter().sum::<f64>() / n,
        max_centerline_error_mm: distances.iter().copied().fold(0.0, f64::max),
        radius_error_mm: model.mean_radius_mm - radius_mm,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use marus_engine::VolumeGeometry;

    /// A label volume of a tube of `radius` along a slanted line, 255 inside.
    fn tube(radius: f64, centerline: &[Point3<f64>]) -> Volume {
        let geometry = VolumeGeometry::new(
            Vector3::new(-5.0, -15.0, -25.0),
            Vector3::repeat(0.5),
            [121, 61, 51],
        )
        .unwrap();
        let mut v = Volume::zeros(geometry.clone());
        for k in 0..51 {
            for j in 0..61 {
                for i in 0..121 {
                    let p = Point3::from(geometry.voxel_centre_mm(f64::from(i), f64::from(j), f64::from(k)));
                    if marus_pipeline::line::polyline::distance_to(&p, centerline) < radius {
                        v.voxels[geometry.index(i, j, k)] = 255;
                    }
                }
            }
        }
        v
    }

    #[test]
    fn an_oblique_tube_gives_its_centre_line_and_radius() {
        let truth = [Point3::new(-10.0, -6.0, -14.0), Point3::new(60.0, 4.0, -10.0)];
        let labels = tube(2.5, &truth);
        // The guide runs 3 mm off the vessel and at another angle, as a probe path above it would.
        let guide = [Point3::new(0.0, -3.0, -11.0), Point3::new(50.0, 0.0, -11.0)];
        let model = vessel_model(&labels, &guide, &ModelSettings::default()).expect("a vessel");
        let imaged = vec![1u16; labels.voxels.len()];
        let agreement = label_agreement(&labels, &imaged, &model, &truth, 2.5);
        assert!(agreement.centerline_error_mm < 0.15, "{agreement:?}");
        assert!(agreement.radius_error_mm.abs() < 0.1, "{agreement:?}");
        assert!(agreement.dice > 0.99, "{agreement:?}");
        assert!(model.max_jump_mm < 1.5, "{}", model.max_jump_mm);
        assert!(model.length_mm > 45.0, "{}", model.length_mm);
    }

    #[test]
    fn a_vessel_shifted_halfway_shows_as_a_jump_and_a_worse_agreement() {
        let truth = [Point3::new(-10.0, 0.0, -12.0), Point3::new(60.0, 0.0, -12.0)];
        let mut labels = tube(2.5, &truth);
        let moved = tube(
            2.5,
            &[Point3::new(-10.0, 6.0, -12.0), Point3::new(60.0, 6.0, -12.0)],
        );
        let g = labels.geometry.clone();
        for k in 0..51 {
            for j in 0..61 {
                for i in 60..121 {
                    let index = g.index(i, j, k);
                    labels.voxels[index] = moved.voxels[index];
                }
            }
        }
        let guide = [Point3::new(0.0, 0.0, -11.0), Point3::new(50.0, 0.0, -11.0)];
        let model = vessel_model(&labels, &guide, &ModelSettings::default()).expect("a vessel");
        assert!(model.max_jump_mm > 4.0, "{}", model.max_jump_mm);
        let imaged = vec![1u16; labels.voxels.len()];
        let agreement = label_agreement(&labels, &imaged, &model, &truth, 2.5);
        assert!(agreement.dice < 0.6, "{agreement:?}");
        assert!(agreement.max_centerline_error_mm > 4.0, "{agreement:?}");
    }

    #[test]
    fn no_lumen_gives_no_model() {
        let labels = tube(2.5, &[Point3::new(0.0, 100.0, 0.0), Point3::new(1.0, 100.0, 0.0)]);
        let guide = [Point3::new(0.0, 0.0, -11.0), Point3::new(50.0, 0.0, -11.0)];
        assert!(vessel_model(&labels, &guide, &ModelSettings::default()).is_none());
    }
}
