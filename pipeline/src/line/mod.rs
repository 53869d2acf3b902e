//! Sweep-line extraction (paper Sec. II-C, Algorithm 1): the red line drawn on the skin between the
//! two end markers, as an ordered 2D centre line from the start marker to the end marker.
//!
//! ```text
//!   RGB --YCrCb--> ROI (Cb/Cr of the skin along the marker segment)
//!       --N_s seed lines across the segment--> Cr maximum on each = seed
//!       --Eq. 2 boundary test (Cr, then grey)--> seeds on the stroke
//!       --bidirectional moving-box search--> visible pieces of the centre line, visible fraction
//! ```
//!
//! Two methods share the seeds and the box parameters (the paper's defaults: `B_w = 20 px`,
//! `B_h = 100 px`, `I_rt = 25`, `N_ep = 10`, Eq. 2 threshold 10 over `j = 1..8`):
//! [`ExtractionMethod::Paper`] is Algorithm 1 generalised to any line direction (the box steps along
//! the marker segment) with per-column means as the centre line; [`ExtractionMethod::Tracking`]
//! follows the line's local direction with sub-pixel cross-section centres, a contrast test on seeds
//! and a clean stop at occluders (see [`search`]). `pipeline/tests/vision_stages.rs` measures both.
//!
//! Hidden parts (the probe, the robot arm) split the result into pieces; the visible fraction is the
//! visible length over the visible length plus the gaps (interior gaps, and the stretches from each
//! end marker to the nearest piece beyond `end_gap_allowance_mm`, since a line is drawn up to near
//! its markers, not into them).
//!
//! ROI: the paper samples the segment between the markers; when the line is drawn straight from marker
//! to marker that segment is all ink, so two parallels three marker radii away are sampled too. Ink
//! pixels (darker than skin, so off the skin's Cb range) are in the ROI by their Cr.

pub mod polyline;
pub mod search;
pub mod seeds;
pub mod ycrcb;

use image::RgbImage;
use nalgebra::Point2;
use serde::{Deserialize, Serialize};

pub use search::{Trace, TraceTarget, paper_search, trace};
pub use seeds::{Chord, Seed, SeedRejection, find_seeds};
pub use ycrcb::{Channel, ChromaPlanes, ChromaRoi};

/// Which box search to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExtractionMethod {
    /// Algorithm 1 as published (generalised to any line direction).
    Paper,
    /// Direction-following search with sub-pixel centres (this crate's improvement).
    #[default]
    Tracking,
}

/// Parameters of the extraction (defaults: the paper's values where it gives them).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LineParams {
    /// Method.
    pub method: ExtractionMethod,
    /// Number of seed lines `N_s` (the paper does not state it).
    pub seed_lines: usize,
    /// Eq. 2 threshold (paper: 10).
    pub boundary_threshold: f64,
    /// Eq. 2 steps `j = 1..=steps` (paper: 8).
    pub boundary_steps: usize,
    /// Moving box length along the line, `B_w` (paper: 20 px).
    pub box_width_px: usize,
    /// Moving box extent across the line, `B_h` (paper: 100 px).
    pub box_height_px: usize,
    /// Relative Cr threshold `I_rt` (paper: 25).
    pub relative_threshold: f64,
    /// Pixels a box must hold to continue, `N_ep` (paper: 10).
    pub min_box_pixels: usize,
    /// Extra Cb/Cr margin of the ROI beyond the skin's spread.
    pub roi_margin: f64,
    /// Half length of the seed lines as a fraction of the marker distance (at least `B_h / 2`).
    pub seed_half_length_fraction: f64,
    /// Tracking: a seed or stroke pixel must be redder (Cr) than the skin by this much.
    pub min_seed_contrast: f64,
    /// Tracking: widest plausible stroke, pixels.
    pub max_stroke_width_px: f64,
    /// Cross-sections without the stroke before a search stops (an occluder's edge), pixels.
    pub max_gap_px: usize,
    /// Distance from an end marker's centre within which a missing line is not "hidden", mm.
    pub end_gap_allowance_mm: f64,
}

impl Default for LineParams {
    fn default() -> Self {
        Self {
            method: ExtractionMethod::Tracking,
            seed_lines: 10,
            boundary_threshold: 10.0,
            boundary_steps: 8,
            box_width_px: 20,
            box_height_px: 100,
            relative_threshold: 25.0,
            min_box_pixels: 10,
            roi_margin: 10.0,
            seed_half_length_fraction: 0.3,
            min_seed_contrast: 12.5,
            max_stroke_width_px: 25.0,
            max_gap_px: 3,
            end_gap_allowance_mm: 16.0,
        }
    }
}

/// The two end markers in the image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineEnds {
    /// Start marker centre, pixels.
    pub start_px: Point2<f64>,
    /// End marker centre, pixels.
    pub end_px: Point2<f64>,
    /// Start marker radius, pixels.
    pub start_radius_px: f64,
    /// End marker radius, pixels.
    pub end_radius_px: f64,
    /// Marker sphere radius, mm (converts `end_gap_allowance_mm` to pixels).
    pub sphere_radius_mm: f64,
}

/// Why no line was found.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LineError {
    /// The end markers are at the same place.
    #[error("the end markers coincide in the image ({0:?})")]
    MarkersCoincide([f64; 2]),
    /// The marker segment lies outside the image.
    #[error("the segment between the end markers has too few pixels in the image for a skin colour")]
    NoSkinSamples,
    /// No seed passed the tests.
    #[error("no line between the end markers: none of the {tried} seed lines crosses a stroke ({rejected})")]
    NoSeeds {
        /// Seed lines tried.
        tried: usize,
        /// Summary of the rejections.
        rejected: String,
    },
    /// Seeds but no visible centre line.
    #[error("seeds were found but the box search found no line")]
    NothingTraced,
}

/// The extracted line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExtractedLine {
    /// Visible pieces of the centre line, each ordered from the start marker towards the end marker.
    pub pieces: Vec<Vec<[f64; 2]>>,
    /// Every seed candidate (accepted and rejected), in order along the marker segment.
    pub seeds: Vec<Seed>,
    /// Visible fraction of the line between the end markers.
    pub visible_fraction: f64,
    /// Median equivalent stroke width, pixels (tracking method; 0 for the paper's).
    pub stroke_width_px: f64,
    /// Distance from the start marker to the line's first point and from its last point to the end
    /// marker, pixels.
    pub end_gaps_px: [f64; 2],
    /// End gaps up to this are the undrawn stretch next to a marker, not a hidden part, pixels.
    pub end_allowance_px: f64,
    /// The skin ROI used.
    pub roi: ChromaRoi,
    /// Method used.
    pub method: ExtractionMethod,
}

impl ExtractedLine {
    /// All visible centre-line points in order (the pieces concatenated).
    pub fn polyline(&self) -> Vec<Point2<f64>> {
        self.pieces
            .iter()
            .flatten()
            .map(|p| Point2::new(p[0], p[1]))
            .collect()
    }

    /// The pieces as points.
    pub fn piece_points(&self) -> Vec<Vec<Point2<f64>>> {
        self.pieces
            .iter()
            .map(|piece| piece.iter().map(|p| Point2::new(p[0], p[1])).collect())
            .collect()
    }

    /// Number of accepted seeds.
    pub fn accepted_seeds(&self) -> usize {
        self.seeds.iter().filter(|s| s.accepted()).count()
    }
}

/// Half length of the seed lines for a marker segment of `length_px`.
fn seed_half_length(length_px: f64, params: &LineParams) -> f64 {
    (params.seed_half_length_fraction * length_px).max(0.5 * params.box_height_px as f64)
}

/// How far around the marker segment the extraction reads the image, pixels.
pub fn search_margin_px(length_px: f64, params: &LineParams) -> f64 {
    seed_half_length(length_px, params) + 0.5 * params.box_height_px as f64 + params.box_width_px as f64
}

/// The YCrCb planes covering everything the extraction between `ends` reads.
pub fn planes_for(rgb: &RgbImage, ends: &LineEnds, params: &LineParams) -> ChromaPlanes {
    let length = (ends.end_px - ends.start_px).norm();
    let margin = search_margin_px(length, params);
    let min = ends.start_px.inf(&ends.end_px);
    let max = ends.start_px.sup(&ends.end_px);
    ChromaPlanes::new(
        rgb,
        (min.x - margin).floor() as i64,
        (min.y - margin).floor() as i64,
        (max.x + margin).ceil() as i64,
        (max.y + margin).ceil() as i64,
    )
}

/// The ROI from the marker segment and two parallels three marker radii either side of it: the
/// paper samples the segment only, which is all ink when the line is drawn straight from marker to
/// marker; with the parallels, the skin is the majority of the samples either way.
fn segment_roi(
    planes: &ChromaPlanes,
    chord: &Chord,
    ends: &LineEnds,
    params: &LineParams,
) -> Result<ChromaRoi, LineError> {
    let from = 2.0 * ends.start_radius_px + 1.0;
    let to = chord.length - 2.0 * ends.end_radius_px - 1.0;
    let offset = 1.5 * (ends.start_radius_px + ends.end_radius_px);
    let mut samples = Vec::new();
    for t in [-offset, 0.0, offset] {
        let mut s = from;
        while s <= to {
            let p = chord.point(s, t);
            if let (Some(cr), Some(cb)) = (planes.sample(Channel::Cr, p), planes.sample(Channel::Cb, p)) {
                samples.push((cr, cb));
            }
            s += 1.0;
        }
    }
    ChromaRoi::from_segment_samples(&samples, params.roi_margin as f32).ok_or(LineError::NoSkinSamples)
}

/// Counts the seeds that pass for a candidate pair of end markers (used to tell which two markers a
/// line joins); 0 when the pair is unusable. `planes` must cover [`planes_for`]'s region.
pub fn line_evidence(planes: &ChromaPlanes, ends: &LineEnds, params: &LineParams) -> usize {
    let Some(chord) = Chord::new(ends.start_px, ends.end_px) else {
        return 0;
    };
    let Ok(roi) = segment_roi(planes, &chord, ends, params) else {
        return 0;
    };
    let params = LineParams {
        method: ExtractionMethod::Tracking,
        ..*params
    };
    find_seeds(
        planes,
        &roi,
        &chord,
        seed_half_length(chord.length, &params),
        &params,
    )
    .iter()
    .filter(|s| s.accepted())
    .count()
}

/// Extracts the line between two end markers of a colour image.
pub fn extract_line(
    rgb: &RgbImage,
    ends: &LineEnds,
    params: &LineParams,
) -> Result<ExtractedLine, LineError> {
    extract_line_in(&planes_for(rgb, ends, params), ends, params)
}

/// Extracts the line from YCrCb planes that cover [`planes_for`]'s region (converted once when many
/// marker pairs are tried).
pub fn extract_line_in(
    planes: &ChromaPlanes,
    ends: &LineEnds,
    params: &LineParams,
) -> Result<ExtractedLine, LineError> {
    let chord = Chord::new(ends.start_px, ends.end_px)
        .ok_or(LineError::MarkersCoincide([ends.start_px.x, ends.start_px.y]))?;
    let roi = segment_roi(planes, &chord, ends, params)?;
    let half_width = seed_half_length(chord.length, params);
    let seeds = find_seeds(planes, &roi, &chord, half_width, params);
    let accepted: Vec<Seed> = seeds.iter().copied().filter(Seed::accepted).collect();
    if accepted.is_empty() {
        let rejected = seeds
            .iter()
            .filter_map(|s| s.rejection)
            .map(|r| format!("{r:?}"))
            .collect::<Vec<_>>()
            .join(", ");
        return Err(LineError::NoSeeds {
            tried: seeds.len(),
            rejected,
        });
    }
    let (pieces, widths) = match params.method {
        ExtractionMethod::Paper => (paper_search(planes, &roi, &chord, &accepted, params), Vec::new()),
        ExtractionMethod::Tracking => track_between_seeds(planes, &roi, &chord, &accepted, ends, params),
    };
    let pieces: Vec<Vec<Point2<f64>>> = pieces.into_iter().filter(|p| p.len() >= 2).collect();
    if pieces.is_empty() {
        return Err(LineError::NothingTraced);
    }
    let visible_fraction = visible_fraction(&pieces, ends, params);
    let first = pieces[0][0];
    let last = *pieces[pieces.len() - 1]
        .last()
        .expect("pieces have at least two points");
    let end_gaps_px = [(first - ends.start_px).norm(), (last - ends.end_px).norm()];
    let end_allowance_px = end_allowance_px(ends, params);
    let stroke_width_px = {
        let mut w = widths;
        if w.is_empty() {
            0.0
        } else {
            let mid = w.len() / 2;
            *w.select_nth_unstable_by(mid, f64::total_cmp).1
        }
    };
    Ok(ExtractedLine {
        pieces: pieces
            .into_iter()
            .map(|piece| piece.into_iter().map(|p| [p.x, p.y]).collect())
            .collect(),
        seeds,
        visible_fraction,
        stroke_width_px,
        end_gaps_px,
        end_allowance_px,
        roi,
        method: params.method,
    })
}

/// The tracking search between consecutive seeds, stitched into ordered pieces.
fn track_between_seeds(
    planes: &ChromaPlanes,
    roi: &ChromaRoi,
    chord: &Chord,
    seeds: &[Seed],
    ends: &LineEnds,
    params: &LineParams,
) -> (Vec<Vec<Point2<f64>>>, Vec<f64>) {
    let mut pieces: Vec<Vec<Point2<f64>>> = Vec::new();
    let mut widths: Vec<f64> = Vec::new();
    // From the first seed back to the start marker.
    let to_start = trace(
        planes,
        roi,
        chord,
        seeds[0].point(),
        seeds[0].cr,
        &TraceTarget {
            s_px: 0.0,
            sign: -1.0,
            marker: Some((ends.start_px, ends.start_radius_px)),
        },
        params,
    );
    widths.extend(&to_start.widths_px);
    let mut current: Vec<Point2<f64>> = to_start.points.iter().rev().copied().collect();
    current.push(seeds[0].point());
    for (i, seed) in seeds.iter().enumerate() {
        let next = seeds.get(i + 1);
        let target = TraceTarget {
            s_px: next.map_or(chord.length, |n| n.s_px),
            sign: 1.0,
            marker: if next.is_none() {
                Some((ends.end_px, ends.end_radius_px))
            } else {
                None
            },
        };
        let forward = trace(planes, roi, chord, seed.point(), seed.cr, &target, params);
        widths.extend(&forward.widths_px);
        let Some(next) = next else {
            current.extend(&forward.points);
            break;
        };
        if forward.reached {
            current.extend(&forward.points);
            current.push(next.point());
            continue;
        }
        let backward = trace(
            planes,
            roi,
            chord,
            next.point(),
            next.cr,
            &TraceTarget {
                s_px: seed.s_px,
                sign: -1.0,
                marker: None,
            },
            params,
        );
        widths.extend(&backward.widths_px);
        if backward.reached {
            // The forward search stopped early (a local defect); the backward one went through.
            current.extend(backward.points.iter().rev());
        } else {
            current.extend(&forward.points);
            pieces.push(std::mem::take(&mut current));
            current.extend(backward.points.iter().rev());
        }
        current.push(next.point());
    }
    pieces.push(current);
    (pieces, widths)
}

/// `end_gap_allowance_mm` in pixels, at the scale of the end markers (11.5 mm spheres).
fn end_allowance_px(ends: &LineEnds, params: &LineParams) -> f64 {
    let px_per_mm = 0.5 * (ends.start_radius_px + ends.end_radius_px) / ends.sphere_radius_mm.max(1e-3);
    params.end_gap_allowance_mm * px_per_mm
}

/// Visible length over visible length plus gaps (see the module doc).
fn visible_fraction(pieces: &[Vec<Point2<f64>>], ends: &LineEnds, params: &LineParams) -> f64 {
    let visible: f64 = pieces.iter().map(|p| polyline::length(p)).sum();
    let mut hidden: f64 = pieces
        .windows(2)
        .map(|w| (w[1][0] - w[0][w[0].len() - 1]).norm())
        .sum();
    let allowance = end_allowance_px(ends, params);
    if let (Some(first), Some(last)) = (
        pieces.first().and_then(|p| p.first()),
        pieces.last().and_then(|p| p.last()),
    ) {
        hidden += ((first - ends.start_px).norm() - allowance).max(0.0);
        hidden += ((last - ends.end_px).norm() - allowance).max(0.0);
    }
    if visible + hidden <= 0.0 {
        0.0
    } else {
        visible / (visible + hidden)
    }
}
