//! Seed points (Algorithm 1's input): `N_s` seed lines across the segment between the end markers,
//! the Cr maximum on each, and the boundary test of Eq. 2 that drops seeds not on the stroke.
//!
//! Eq. 2, for a seed `p` and a unit direction `d` across the line (the paper's ±y for a line along x):
//! `f = max_{j=1..8} |I(p + (j+1) d) - I(p + j d)|`, on Cr first and, where that is close to zero
//! (< 10), on grey. The paper drops a seed when both `f_up` and `f_down` are close to zero; the
//! tracking method asks for an edge on both sides (a stroke has two).

use nalgebra::{Point2, Vector2};
use serde::{Deserialize, Serialize};

use super::ycrcb::{Channel, ChromaPlanes, ChromaRoi};
use super::{ExtractionMethod, LineParams};

/// The segment between the two end markers, as a frame: `s` along it from the start marker, `t` across.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chord {
    /// Start marker, pixels.
    pub start: Point2<f64>,
    /// Unit vector from start to end.
    pub along: Vector2<f64>,
    /// Unit vector across (`along` turned by +90°).
    pub across: Vector2<f64>,
    /// Length, pixels.
    pub length: f64,
}

impl Chord {
    /// The frame of the segment `start -> end`; `None` when they coincide.
    pub fn new(start: Point2<f64>, end: Point2<f64>) -> Option<Self> {
        let delta = end - start;
        let length = delta.norm();
        if length < 1e-9 || !length.is_finite() {
            return None;
        }
        let along = delta / length;
        Some(Self {
            start,
            along,
            across: Vector2::new(-along.y, along.x),
            length,
        })
    }

    /// The image point at `(s, t)`.
    pub fn point(&self, s: f64, t: f64) -> Point2<f64> {
        self.start + self.along * s + self.across * t
    }

    /// `(s, t)` of an image point.
    pub fn coordinates(&self, p: Point2<f64>) -> (f64, f64) {
        let d = p - self.start;
        (d.dot(&self.along), d.dot(&self.across))
    }
}

/// Why a seed was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "reason")]
pub enum SeedRejection {
    /// No pixel of the seed line is in the ROI.
    OutsideRoi,
    /// Eq. 2 found no boundary on both sides, on Cr nor on grey.
    NoBoundary,
    /// The Cr maximum is not redder than the skin by `min_seed_contrast` (improved method).
    LowContrast {
        /// Peak Cr minus the skin's Cr on that seed line.
        contrast: f32,
    },
    /// The red run is wider than any stroke (improved method).
    TooWide {
        /// Its width, pixels.
        width_px: f64,
    },
}

/// A seed candidate on one seed line.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Seed {
    /// Where it is, pixels (sub-pixel for the improved method).
    pub pixel: [f64; 2],
    /// Position along the marker segment, pixels.
    pub s_px: f64,
    /// Cr at the seed.
    pub cr: f32,
    /// Equivalent width of the red run, pixels (improved method; 0 for the paper's).
    pub width_px: f64,
    /// Why it was dropped; `None` for an accepted seed.
    pub rejection: Option<SeedRejection>,
}

impl Seed {
    /// Whether the seed passed the tests.
    pub fn accepted(&self) -> bool {
        self.rejection.is_none()
    }

    /// The position as a point.
    pub fn point(&self) -> Point2<f64> {
        Point2::new(self.pixel[0], self.pixel[1])
    }
}

/// Eq. 2 on one side: the largest step between consecutive samples `j` and `j + 1`, `j = 1..=steps`.
fn boundary_feature(
    planes: &ChromaPlanes,
    channel: Channel,
    p: Point2<f64>,
    direction: Vector2<f64>,
    steps: usize,
    bilinear: bool,
) -> f32 {
    let read = |k: usize| {
        let q = p + direction * k as f64;
        if bilinear {
            planes.sample(channel, q)
        } else {
            planes.nearest(channel, q)
        }
    };
    (1..=steps)
        .filter_map(|j| Some((read(j + 1)? - read(j)?).abs()))
        .fold(0.0, f32::max)
}

/// The paper's reading of Eq. 2: a seed is dropped when `f_up` and `f_down` are both close to zero
/// on Cr, and again on grey.
pub fn passes_boundary_test_either_side(
    planes: &ChromaPlanes,
    p: Point2<f64>,
    across: Vector2<f64>,
    steps: usize,
    threshold: f32,
) -> bool {
    let any = |channel| {
        boundary_feature(planes, channel, p, across, steps, false) >= threshold
            || boundary_feature(planes, channel, p, -across, steps, false) >= threshold
    };
    any(Channel::Cr) || any(Channel::Luma)
}

/// Whether Eq. 2 finds a boundary on both sides (a stroke has two edges), on Cr or else on grey: the
/// stricter form the tracking method uses.
pub fn passes_boundary_test(
    planes: &ChromaPlanes,
    p: Point2<f64>,
    across: Vector2<f64>,
    steps: usize,
    threshold: f32,
    bilinear: bool,
) -> bool {
    let both = |channel| {
        boundary_feature(planes, channel, p, across, steps, bilinear) >= threshold
            && boundary_feature(planes, channel, p, -across, steps, bilinear) >= threshold
    };
    both(Channel::Cr) || both(Channel::Luma)
}

/// The seeds of all `N_s` seed lines, in order along the segment.
pub fn find_seeds(
    planes: &ChromaPlanes,
    roi: &ChromaRoi,
    chord: &Chord,
    half_width_px: f64,
    params: &LineParams,
) -> Vec<Seed> {
    let count = params.seed_lines.max(1);
    let reach = half_width_px.ceil() as i64;
    (1..=count)
        .map(|i| {
            let s = chord.length * i as f64 / (count + 1) as f64;
            match params.method {
                ExtractionMethod::Paper => paper_seed(planes, roi, chord, s, reach, params),
                ExtractionMethod::Tracking => refined_seed(planes, roi, chord, s, reach, params),
            }
        })
        .collect()
}

fn paper_seed(
    planes: &ChromaPlanes,
    roi: &ChromaRoi,
    chord: &Chord,
    s: f64,
    reach: i64,
    params: &LineParams,
) -> Seed {
    let best = (-reach..=reach)
        .filter_map(|t| {
            let p = chord.point(s, t as f64);
            let p = Point2::new(p.x.round(), p.y.round());
            roi.cr_nearest(planes, p).map(|cr| (p, cr))
        })
        .max_by(|a, b| a.1.total_cmp(&b.1));
    let Some((p, cr)) = best else {
        return Seed {
            pixel: chord.point(s, 0.0).coords.into(),
            s_px: s,
            cr: 0.0,
            width_px: 0.0,
            rejection: Some(SeedRejection::OutsideRoi),
        };
    };
    let passes = passes_boundary_test_either_side(
        planes,
        p,
        chord.across,
        params.boundary_steps,
        params.boundary_threshold as f32,
    );
    Seed {
        pixel: [p.x, p.y],
        s_px: s,
        cr,
        width_px: 0.0,
        rejection: (!passes).then_some(SeedRejection::NoBoundary),
    }
}

/// A cross-section of the stroke: where its Cr run is, how wide and how red.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CrossSection {
    /// Offset of the run's weighted centre from the profile's origin, pixels.
    pub centre: f64,
    /// Equivalent width (area over peak), pixels.
    pub width: f64,
    /// Peak Cr.
    pub peak: f32,
    /// Samples of the run within the relative threshold of the reference.
    pub matched: usize,
}

/// Finds the red run of a profile (`values[k]` at offset `k - origin`, `None` outside the ROI) near
/// `prefer` (an offset), its sub-pixel centre weighted by the Cr above the skin, and its width.
/// With a `reference`, only samples within `relative_threshold` of it count as matched (Algorithm 1);
/// without, the run is the half-maximum run around the profile's maximum.
pub fn cross_section(
    values: &[Option<f32>],
    origin: usize,
    prefer: f64,
    skin_cr: f32,
    reference: Option<(f32, f32)>,
    min_contrast: f32,
) -> Option<CrossSection> {
    let level = |v: Option<f32>| v.unwrap_or(f32::NEG_INFINITY);
    let is_core = |v: Option<f32>| match reference {
        Some((r, tolerance)) => v.is_some_and(|v| (v - r).abs() <= tolerance && v - skin_cr >= min_contrast),
        None => false,
    };
    // Candidate runs.
    let mut runs: Vec<(usize, usize)> = Vec::new();
    if reference.is_some() {
        let mut k = 0;
        while k < values.len() {
            if is_core(values[k]) {
                let start = k;
                while k < values.len() && is_core(values[k]) {
                    k += 1;
                }
                runs.push((start, k - 1));
            } else {
                k += 1;
            }
        }
    } else {
        let (peak_index, peak) = values
            .iter()
            .enumerate()
            .max_by(|a, b| level(*a.1).total_cmp(&level(*b.1)))?;
        let peak = (*peak)?;
        if peak - skin_cr < min_contrast {
            return None;
        }
        let half = skin_cr + 0.5 * (peak - skin_cr);
        let (mut lo, mut hi) = (peak_index, peak_index);
        while lo > 0 && level(values[lo - 1]) >= half {
            lo -= 1;
        }
        while hi + 1 < values.len() && level(values[hi + 1]) >= half {
            hi += 1;
        }
        runs.push((lo, hi));
    }
    let distance = |run: &(usize, usize)| ((run.0 + run.1) as f64 * 0.5 - origin as f64 - prefer).abs();
    let &(lo, hi) = runs.iter().min_by(|a, b| distance(a).total_cmp(&distance(b)))?;
    // Weighted centre over the run and two samples either side (the anti-aliased edges).
    let (from, to) = (lo.saturating_sub(2), (hi + 2).min(values.len() - 1));
    let mut peak = f32::NEG_INFINITY;
    let (mut sw, mut swk) = (0.0f64, 0.0f64);
    for (k, v) in values.iter().enumerate().take(to + 1).skip(from) {
        if let Some(v) = v {
            let w = f64::from((v - skin_cr).max(0.0));
            sw += w;
            swk += w * k as f64;
            peak = peak.max(*v);
        }
    }
    if sw <= 0.0 {
        return None;
    }
    Some(CrossSection {
        centre: swk / sw - origin as f64,
        width: sw / f64::from((peak - skin_cr).max(1e-3)),
        peak,
        matched: hi - lo + 1,
    })
}

fn refined_seed(
    planes: &ChromaPlanes,
    roi: &ChromaRoi,
    chord: &Chord,
    s: f64,
    reach: i64,
    params: &LineParams,
) -> Seed {
    let values: Vec<Option<f32>> = (-reach..=reach)
        .map(|t| roi.cr_at(planes, chord.point(s, t as f64)))
        .collect();
    let rejected = |rejection, cr, width_px| Seed {
        pixel: chord.point(s, 0.0).coords.into(),
        s_px: s,
        cr,
        width_px,
        rejection: Some(rejection),
    };
    let mut in_roi: Vec<f32> = values.iter().flatten().copied().collect();
    if in_roi.is_empty() {
        return rejected(SeedRejection::OutsideRoi, 0.0, 0.0);
    }
    // The skin level of this seed line: its median (the stroke is a few per cent of it).
    let mid = in_roi.len() / 2;
    let (_, skin, _) = in_roi.select_nth_unstable_by(mid, f32::total_cmp);
    let skin = *skin;
    let peak = in_roi.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let contrast_min = params.min_seed_contrast as f32;
    let Some(section) = cross_section(&values, reach as usize, 0.0, skin, None, contrast_min) else {
        return rejected(
            SeedRejection::LowContrast {
                contrast: peak - skin,
            },
            peak,
            0.0,
        );
    };
    let p = chord.point(s, section.centre);
    if section.width > params.max_stroke_width_px {
        return Seed {
            pixel: [p.x, p.y],
            ..rejected(
                SeedRejection::TooWide {
                    width_px: section.width,
                },
                section.peak,
                section.width,
            )
        };
    }
    let steps = params
        .boundary_steps
        .max((0.5 * section.width).ceil() as usize + 3);
    let passes = passes_boundary_test(
        planes,
        p,
        chord.across,
        steps,
        params.boundary_threshold as f32,
        true,
    );
    Seed {
        pixel: [p.x, p.y],
        s_px: s,
        cr: section.peak,
        width_px: section.width,
        rejection: (!passes).then_some(SeedRejection::NoBoundary),
    }
}
