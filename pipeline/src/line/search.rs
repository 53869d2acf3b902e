//! The bidirectional moving-box search of Algorithm 1 (lines 5-18), in two forms.
//!
//! **Paper** ([`paper_search`]): a `B_w x B_h` box starting at each seed, its long side across the
//! line, stepping along the marker segment (the paper's x; here the segment's direction, so any line
//! orientation works) towards the next seed and, the other way, the previous one. Pixels whose Cr is
//! within `I_rt` of the reference are trajectory pixels; with more than `N_ep` of them the box moves to
//! the last detected trajectory point and the reference becomes that point's Cr; else the search stops
//! (the line is hidden or ends). Algorithm 1 takes "the last detected point" literally as the last
//! pixel appended in scan order, which is an edge pixel of the stroke: its anti-aliased Cr pulls the
//! reference into the skin within a few boxes. Here the last point is the centre of the detections in
//! the box's last column, the one reading that makes the algorithm work at all. The output is, per
//! column of the segment, the mean position of its trajectory pixels.
//!
//! **Tracking** ([`trace`]): the same box and thresholds, but the box follows the line's own local
//! direction (re-estimated at every cross-section from the last 8 pixels of track), each of its `B_w` cross-sections
//! yields a sub-pixel centre (Cr-weighted centroid of the stroke's run nearest the prediction, the
//! anti-aliased edges included), the reference is the median Cr of the recent centres, pixels count
//! only when redder than the skin by `min_seed_contrast`, and the search ends after `max_gap_px`
//! cross-sections without the stroke (an occluder's edge) rather than running on along the skin.

use std::collections::BTreeMap;

use nalgebra::{Point2, Vector2};

use super::LineParams;
use super::seeds::{Chord, Seed, cross_section};
use super::ycrcb::{ChromaPlanes, ChromaRoi};

/// Algorithm 1 as published (see the module doc): per segment column, the trajectory pixels' mean.
/// Returns the visible pieces, ordered along the segment.
pub fn paper_search(
    planes: &ChromaPlanes,
    roi: &ChromaRoi,
    chord: &Chord,
    seeds: &[Seed],
    params: &LineParams,
) -> Vec<Vec<Point2<f64>>> {
    let mut columns: BTreeMap<i64, std::collections::BTreeSet<i64>> = BTreeMap::new();
    let half_height = (params.box_height_px / 2) as i64;
    let box_width = params.box_width_px.max(1) as i64;
    let tolerance = params.relative_threshold as f32;
    let cr_at = |m: i64, n: i64| roi.cr_nearest(planes, chord.point(m as f64, n as f64));
    for (i, seed) in seeds.iter().enumerate() {
        let (s0, t0) = chord.coordinates(seed.point());
        let forward_target = seeds.get(i + 1).map_or(chord.length, |n| n.s_px).round() as i64;
        let backward_target = if i > 0 {
            seeds[i - 1].s_px.round() as i64
        } else {
            0
        };
        for (direction, target) in [(1i64, forward_target), (-1i64, backward_target)] {
            let (mut x, mut y) = (s0.round() as i64, t0.round() as i64);
            let mut reference = cr_at(x, y).unwrap_or(seed.cr);
            let mut boxes = 0;
            while (x - target) * direction < 0 && boxes < 10_000 {
                boxes += 1;
                let mut matched = 0usize;
                let mut last_column: Option<(i64, Vec<i64>)> = None;
                for k in 0..box_width {
                    let m = x + direction * k;
                    let mut in_column = Vec::new();
                    for n in y - half_height..y + half_height {
                        if let Some(v) = cr_at(m, n)
                            && (v - reference).abs() <= tolerance
                        {
                            columns.entry(m).or_default().insert(n);
                            in_column.push(n);
                            matched += 1;
                        }
                    }
                    if !in_column.is_empty() {
                        last_column = Some((m, in_column));
                    }
                }
                let Some((m, ns)) = last_column else {
                    break;
                };
                if matched <= params.min_box_pixels || (m - x) * direction <= 0 {
                    break;
                }
                let centre = ns.iter().sum::<i64>() as f64 / ns.len() as f64;
                x = m;
                y = centre.round() as i64;
                if let Some(v) = cr_at(x, y) {
                    reference = v;
                }
            }
        }
    }
    // Column means, split into pieces where columns are missing.
    let mut pieces: Vec<Vec<Point2<f64>>> = Vec::new();
    let mut previous: Option<i64> = None;
    for (m, ns) in &columns {
        let t = ns.iter().sum::<i64>() as f64 / ns.len() as f64;
        let point = chord.point(*m as f64, t);
        if previous.is_none_or(|p| m - p > params.max_gap_px as i64 + 1) {
            pieces.push(Vec::new());
        }
        pieces.last_mut().expect("a piece was just pushed").push(point);
        previous = Some(*m);
    }
    pieces
}

/// Length of track over which the tracking search measures the line's local direction, pixels.
const DIRECTION_BASELINE_PX: usize = 8;

/// One direction of the tracking search from a seed.
#[derive(Debug, Clone, PartialEq)]
pub struct Trace {
    /// Centre-line points from the seed (excluded) onwards.
    pub points: Vec<Point2<f64>>,
    /// Equivalent stroke width at each point, pixels.
    pub widths_px: Vec<f64>,
    /// Whether it reached its target (the next seed or the end marker's neighbourhood).
    pub reached: bool,
}

/// Where a trace should stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceTarget {
    /// Stop once the segment coordinate `s` passes this value (in the trace's direction).
    pub s_px: f64,
    /// +1 to move towards the end marker, -1 towards the start marker.
    pub sign: f64,
    /// A marker disc to stop at: centre and radius, pixels.
    pub marker: Option<(Point2<f64>, f64)>,
}

/// Where a trace stops (an occluder, the line's end), drop its last `margin_px` points, and where an
/// occluder's edge cuts the stroke obliquely, the last cross-sections see only part of it and their
/// centres lean to the visible side: drop the trailing ones narrower than 60 % of the trace's median
/// width.
fn trim_cut_cross_sections(trace: &mut Trace, margin_px: usize) {
    // The last few pixels touch the occluder's silhouette, where depth has edge artefacts.
    for _ in 0..margin_px.min(trace.points.len().saturating_sub(1)) {
        trace.points.pop();
        trace.widths_px.pop();
    }
    if trace.widths_px.len() < 5 {
        return;
    }
    let mut sorted = trace.widths_px.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    while trace.widths_px.len() > 1 && trace.widths_px.last().is_some_and(|w| *w < 0.6 * median) {
        trace.widths_px.pop();
        trace.points.pop();
    }
}

/// The tracking search from `start` in `direction` (see the module doc).
pub fn trace(
    planes: &ChromaPlanes,
    roi: &ChromaRoi,
    chord: &Chord,
    start: Point2<f64>,
    reference_cr: f32,
    target: &TraceTarget,
    params: &LineParams,
) -> Trace {
    let half_height = (params.box_height_px / 2) as i64;
    let origin = half_height as usize;
    let box_width = params.box_width_px.max(1);
    let tolerance = params.relative_threshold as f32;
    let contrast = params.min_seed_contrast as f32;
    let skin = roi.skin_cr;
    let mut direction = chord.along * target.sign;
    let mut reference = reference_cr;
    let mut result = Trace {
        points: Vec::new(),
        widths_px: Vec::new(),
        reached: false,
    };
    let mut cursor = start;
    let mut recent_cr: Vec<f32> = vec![reference_cr];
    let max_boxes = (4.0 * chord.length / box_width as f64) as usize + 10;
    let mut last_width = 4.0f64;
    let mut recent_centres: Vec<Point2<f64>> = vec![start];
    'boxes: for _ in 0..max_boxes {
        let mut matched = 0usize;
        let mut found: Vec<(Point2<f64>, f64, f32)> = Vec::new();
        let mut misses = 0usize;
        let mut occluded = false;
        for _ in 0..box_width {
            let predicted = cursor + direction;
            let across = Vector2::new(-direction.y, direction.x);
            let values: Vec<Option<f32>> = (-half_height..=half_height)
                .map(|t| roi.cr_at(planes, predicted + across * t as f64))
                .collect();
            let max_jump = (0.75 * last_width).max(3.0);
            match cross_section(&values, origin, 0.0, skin, Some((reference, tolerance)), contrast) {
                Some(section) if section.centre.abs() <= max_jump => {
                    let centre = predicted + across * section.centre;
                    matched += section.matched;
                    last_width = section.width;
                    found.push((centre, section.width, section.peak));
                    cursor = centre;
                    misses = 0;
                    // Follow the line's turn continuously: the direction over the last few
                    // centres (a box-long straight prediction loses a line that bends sharply).
                    recent_centres.push(centre);
                    if recent_centres.len() > DIRECTION_BASELINE_PX {
                        recent_centres.remove(0);
                    }
                    if let [first, .., last] = recent_centres.as_slice() {
                        let chord_of_recent = last - first;
                        if chord_of_recent.norm() >= 4.0 {
                            let candidate = chord_of_recent.normalize();
                            if candidate.dot(&direction) > 0.5 {
                                direction = candidate;
                            }
                        }
                    }
                }
                _ => {
                    misses += 1;
                    cursor = predicted;
                    if misses > params.max_gap_px {
                        occluded = true;
                        break;
                    }
                }
            }
        }
        for (point, width, peak) in &found {
            let (s, _) = chord.coordinates(*point);
            let past_target = (s - target.s_px) * target.sign >= 0.0;
            let at_marker = target
                .marker
                .is_some_and(|(centre, radius)| (point - centre).norm() <= radius + 2.0);
            if past_target || at_marker {
                result.reached = true;
                break 'boxes;
            }
            result.points.push(*point);
            result.widths_px.push(*width);
            recent_cr.push(*peak);
        }
        if occluded || matched <= params.min_box_pixels || found.is_empty() {
            trim_cut_cross_sections(&mut result, params.max_gap_px);
            break;
        }
        let n = result.points.len();
        let keep = recent_cr.len().saturating_sub(box_width);
        recent_cr.drain(..keep);
        let mut sorted = recent_cr.clone();
        sorted.sort_by(f32::total_cmp);
        reference = sorted[sorted.len() / 2];
        cursor = result.points[n - 1];
    }
    result
}
