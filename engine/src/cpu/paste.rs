//! PLUS's forward paste (nearest and trilinear splat) on the CPU, exact and parallel: the CPU backend's
//! splat path, for PLUS's running mean and for the order-free MEAN's sums.
//!
//! PLUS pastes a frame's pixels one after the other (rows, then each row's two segments, then columns),
//! and MEAN's per-step integer rounding makes a voxel's value depend on the order of its contributions.
//! Here the voxels are shared out instead of the pixels, so that every voxel has one owner that applies
//! its contributions in that order:
//!
//! ```text
//!  a batch of frames' extent along a volume axis their rows cross least, cut into parts of about
//!  equal work:                                                     | part 0 | part 1 | part 2 | ...
//!  each part (in parallel, no part waiting for another between frames): for every frame in order,
//!          for every row, segment by segment, the columns whose voxel lies in the part
//!          (a position is linear along a row, so they are one interval, whose ends move from row to
//!          row by a fixed quotient and remainder: no division per row), pasted
//!          straight into the volume, stepping the fixed-point position by the per-column change
//!          (PLUS's FULL optimisation, the same integers as pixel_position)
//! ```
//!
//! Along a row, consecutive pixels fall into the same voxel (nearest) or the same cell of 8 voxels
//! (trilinear) several times where pixels are finer than voxels: a voxel's or a cell's state is loaded
//! once, updated in registers pixel by pixel, and stored when the row leaves it (nearest LATEST, whose
//! state is its last pixel's whatever it held, stores each pixel without loading). Trilinear pixels on a
//! part's border reach voxels of both parts; each part applies only its own corners. The state equals
//! `compound_splat::compound_sequential`'s (PLUS's single-threaded paster) at any thread count and for
//! any cut, without intermediate records: the work is O(contributions) plus a few additions per row and
//! part. The GPU's sorted paste gets the same order by sorting.
//!
//! In a volume too large for the cache, a frame far from the last one has each row interval's nearest
//! voxel states loaded in one pass before its runs are applied ([`PasteScratch`]): the loads overlap
//! instead of each waiting behind the previous run.
//!
//! The order-free sums ([`sum_frame`]) take the same walk: with one owner per voxel they need no atomic
//! additions, and a nearest run, or a cell's run of trilinear pixels, adds its sums once.

use std::sync::atomic::{AtomicU32, Ordering};

use rayon::prelude::*;

use super::clones::{Build, with_cpu_clones};
use super::compound_sum::FULL_WEIGHT;
use super::splat_common::{
    ALL_COLUMNS, COMPOUNDING_MAX, COMPOUNDING_MEAN, INTERPOLATION_LINEAR, MIN_COMPOUND_WEIGHT, apply_linear,
    apply_nearest, corner_weights, pixel_position, row_segments,
};
use crate::compound::mask::RowSegments;
use crate::layout::{FIXED_ONE, SUBTRACT_FLAG, SplatParams, pack_state, state_acc, state_value};

/// Parts per thread: more parts than threads let rayon balance parts whose work the even split of
/// [`parts_of`] misjudges (and a core taken by another process), but each part walks every row of
/// each frame that reaches it: on 2 cores 4 measured 1.0-1.18x faster than 8 (again 1.05x with the
/// cut across rows), and 2 between 0.93x and 1.11x of 4.
const PARTS_PER_THREAD: usize = 4;
/// The thinnest part, in voxel layers: thinner parts would recompute too many trilinear border pixels.
const MIN_PART_LAYERS: i32 = 4;

/// Reusable per-part room for one row's nearest voxels (kept between frames to avoid reallocating), and
/// where the last frame lay, which decides whether the next one's states are loaded ahead.
#[derive(Debug, Default)]
pub struct PasteScratch {
    voxels: Vec<Vec<u32>>,
    /// The last frame's image corners in the volume, and whether its states were loaded ahead.
    last_frame: Option<([[i32; 3]; 4], bool)>,
}

impl PasteScratch {
    /// Whether frame `p`'s nearest paste into a slab of `states` voxels loads each row interval's
    /// states ahead ([`touch_ahead`]): in a slab too large for the cache, for a frame that moved more
    /// than [`NEAR_LAST_FRAME`] voxels from the last one. A frame near the last one (a sweep at the
    /// probe's frame rate) finds most of its voxels still cached, where the extra pass only costs.
    fn loads_ahead(&mut self, p: &SplatParams, states: usize) -> bool {
        if states < TOUCH_AHEAD_STATES {
            return false;
        }
        let corners = image_corners(p);
        let ahead =
            match self.last_frame {
                // The same frame again, in another slab.
                Some((last, ahead)) if last == corners => ahead,
                Some((last, _)) => last.iter().flatten().zip(corners.iter().flatten()).any(|(a, b)| {
                    (i64::from(*a) - i64::from(*b)).abs() > i64::from(NEAR_LAST_FRAME * FIXED_ONE)
                }),
                None => true,
            };
        self.last_frame = Some((corners, ahead));
        ahead
    }
}

/// The voxels one part owns: a box in volume coordinates, `lo` inclusive, `hi` exclusive, inside the
/// volume and the slab, of which only the cut axis differs between parts.
#[derive(Debug, Clone, Copy)]
struct Part {
    lo: [i32; 3],
    hi: [i32; 3],
    axis: usize,
}

/// The fixed-point volume positions of the image's four corner pixels.
fn image_corners(p: &SplatParams) -> [[i32; 3]; 4] {
    let (w, h) = (p.image[0] as i32 - 1, p.image[1] as i32 - 1);
    [(0, 0), (w, 0), (0, h), (w, h)].map(|(x, y)| pixel_position(p, x, y))
}

/// The first and last voxel layer a frame reaches along each volume axis.
type Layers = [(i32, i32); 3];

/// A frame's [`Layers`], inside the volume and the slab (positions are affine in the pixel, so the
/// image corners bound them). `None` when the frame misses the slab.
fn frame_layers(p: &SplatParams) -> Option<Layers> {
    let (lo, hi) = slab_box(p);
    if p.image[0] == 0 || p.image[1] == 0 {
        return None;
    }
    let corners = image_corners(p);
    let mut ranges = [(0, 0); 3];
    for a in 0..3 {
        let at = corners.map(|c| c[a]);
        // Nearest voxels and trilinear corners both lie within one voxel of floor(position).
        let first = ((at.iter().min()? >> 14) - 1).max(lo[a]);
        let last = ((at.iter().max()? >> 14) + 1).min(hi[a] - 1);
        if first > last {
            return None;
        }
        ranges[a] = (first, last);
    }
    Some(ranges)
}

/// The voxels of `p`'s slab, as a box in volume coordinates: `lo` inclusive, `hi` exclusive.
fn slab_box(p: &SplatParams) -> ([i32; 3], [i32; 3]) {
    (
        [0, 0, p.slab[0] as i32],
        [p.dims[0] as i32, p.dims[1] as i32, p.slab[1] as i32],
    )
}

/// The parts of a batch of frames in one slab (`layers`: each frame's [`frame_layers`]): the batch's
/// voxel range along one volume axis, cut into parts of about equal work.
///
/// - The axis is the one along which the frames' rows span the smallest share of the batch's layers,
///   of those with layers enough for every part: a row then reaches one part or two rather than all
///   of them, and is set up once per part it reaches (NN MEAN insertion 1.18-1.28x faster on 2
///   threads than cutting the axis of most layers, which is often the rows' own).
/// - The cuts split the frames' pixels evenly, each frame's spread evenly over its layers, since a
///   sweep's frames crowd where the probe slowed and the parts of a batch run without waiting for each
///   other.
///
/// `None` when no frame reaches the slab.
fn parts_of(frames: &[(&SplatParams, Option<Layers>)], threads: usize) -> Option<Vec<Part>> {
    let reaching = || frames.iter().filter_map(|(p, layers)| Some((*p, (*layers)?)));
    let (p0, _) = reaching().next()?;
    let (lo, hi) = slab_box(p0);
    // The batch's layers along each axis.
    let spans: Layers = std::array::from_fn(|a| {
        let first = reaching().map(|(_, r)| r[a].0).min().unwrap_or(0);
        let last = reaching().map(|(_, r)| r[a].1).max().unwrap_or(-1);
        (first, last)
    });
    let layers = |a: usize| spans[a].1 - spans[a].0 + 1;
    let wanted = (threads * PARTS_PER_THREAD) as i32 * MIN_PART_LAYERS;
    let row_share = |a: usize| {
        let rows: i64 = reaching()
            .map(|(p, _)| (i64::from(p.volume_from_image_x[a]).abs() * i64::from(p.image[0])) >> 14)
            .sum();
        rows as f64 / f64::from(layers(a))
    };
    let axis = (0..3)
        .filter(|&a| layers(a) >= wanted)
        .min_by(|&a, &b| row_share(a).total_cmp(&row_share(b)))
        .or_else(|| (0..3).rev().max_by_key(|&a| layers(a)))?;
    let (first, last) = spans[axis];
    // Each frame's pixels, spread evenly over its layers.
    let mut work = vec![0.0f64; (last - first + 1) as usize];
    for (p, r) in reaching() {
        let (f, l) = r[axis];
        let per_layer = f64::from(p.image[0]) * f64::from(p.image[1]) / f64::from(l - f + 1);
        for w in &mut work[(f - first) as usize..=(l - first) as usize] {
            *w += per_layer;
        }
    }
    let count = (threads * PARTS_PER_THREAD).min((layers(axis) / MIN_PART_LAYERS).max(1) as usize);
    let total: f64 = work.iter().sum();
    let mut cuts = vec![first];
    let mut done = 0.0;
    for (i, w) in work.iter().enumerate() {
        done += w;
        let layer = first + i as i32 + 1;
        let behind = cuts.len() as f64 * total / count as f64;
        if cuts.len() < count
            && done >= behind
            && layer - cuts[cuts.len() - 1] >= MIN_PART_LAYERS
            && last + 1 - layer >= MIN_PART_LAYERS
        {
            cuts.push(layer);
        }
    }
    cuts.push(last + 1);
    let parts = cuts
        .windows(2)
        .map(|c| {
            let (mut part_lo, mut part_hi) = (lo, hi);
            part_lo[axis] = c[0];
            part_hi[axis] = c[1];
            Part {
                lo: part_lo,
                hi: part_hi,
                axis,
            }
        })
        .collect();
    Some(parts)
}

/// Where a part's contributions go: PLUS's running state ([`PlusState`]) or the order-free MEAN's two
/// sums ([`OrderFreeSums`]).
trait Sink: Sync {
    /// Whether a pixel in both of a row's segments counts once (the sums, as the `compound_sum` kernel
    /// tests membership) rather than once per segment (PLUS's two loops).
    const UNION_OF_SEGMENTS: bool;
    /// Which compilation of the vectorised loops the paste runs.
    fn build(&self) -> Build;
    /// Consecutive pixels' `values` with their nearest voxels (`voxels`, [`OUTSIDE`] where the part
    /// does not own it).
    fn nearest(&self, p: &SplatParams, values: &[u8], voxels: &[u32]);
    /// Consecutive trilinear pixels' `values`, from fixed-point position `start` and `step` apart, in
    /// paste order, every one with its cell inside the volume and a corner in the slab.
    fn linear_pixels(&self, p: &SplatParams, values: &[u8], start: [i32; 3], step: [i32; 3], part: &Part);
}

/// A row's column intervals to paste: its two segments, or (for a [`Sink::UNION_OF_SEGMENTS`]) the
/// first and what of the second lies outside it.
fn row_intervals<S: Sink>(row: RowSegments) -> [[i32; 2]; 3] {
    let (first, second) = ([row[0], row[1]], [row[2], row[3]]);
    if !S::UNION_OF_SEGMENTS || first[0] > first[1] {
        return [first, second, [1, 0]];
    }
    [
        first,
        [second[0], second[1].min(first[0] - 1)],
        [second[0].max(first[1] + 1), second[1]],
    ]
}

/// The bounds on a row's position that decide which of its columns a part pastes, as `(axis, lo, hi)`:
/// on the cut axis, rounding into the part (nearest) or a cell with a corner in it (trilinear: floor
/// in `[lo - 1, hi - 1]`); for trilinear also PLUS's bounds test, the whole cell inside the volume
/// (`floor(position) + (fraction != 0) < dims` on each axis, that is `0 <= position <= (dims - 1) *
/// FIXED_ONE`) and a corner in the slab's z range (`floor(z)` in `[slab start - 1, slab end - 1]`).
/// Each is linear in the position, which is affine along the row, so the columns that pass are one
/// interval per bound and the pixels are not tested one by one.
fn part_bounds(p: &SplatParams, part: &Part) -> ([(usize, i32, i32); 5], usize) {
    let a = part.axis;
    let mut bounds = [(0, 0, 0); 5];
    if p.mode[0] != INTERPOLATION_LINEAR {
        let reach = (
            a,
            part.lo[a] * FIXED_ONE - FIXED_ONE / 2,
            part.hi[a] * FIXED_ONE - FIXED_ONE / 2 - 1,
        );
        bounds[0] = reach;
        return (bounds, 1);
    }
    bounds[0] = (a, (part.lo[a] - 1) * FIXED_ONE, part.hi[a] * FIXED_ONE - 1);
    for axis in 0..3 {
        bounds[1 + axis] = (axis, 0, (p.dims[axis] as i32 - 1) * FIXED_ONE);
    }
    bounds[4] = (
        2,
        (p.slab[0] as i32 - 1) * FIXED_ONE,
        p.slab[1] as i32 * FIXED_ONE - 1,
    );
    (bounds, 5)
}

/// `floor(n / d)` for `n = n0 + y dn` and a fixed `d > 0`, stepped from row `y` to `y + 1` by an
/// addition and a comparison instead of a division: the quotient and the remainder in `[0, d)` move by
/// the fixed quotient and remainder of `dn / d`, carrying one when the remainder reaches `d`.
#[derive(Debug, Clone, Copy)]
struct SteppedQuotient {
    quotient: i64,
    remainder: i64,
    step_quotient: i64,
    step_remainder: i64,
    divisor: i64,
}

impl SteppedQuotient {
    fn new(n0: i64, dn: i64, divisor: i64) -> Self {
        Self {
            quotient: n0.div_euclid(divisor),
            remainder: n0.rem_euclid(divisor),
            step_quotient: dn.div_euclid(divisor),
            step_remainder: dn.rem_euclid(divisor),
            divisor,
        }
    }

    #[inline]
    fn advance(&mut self) {
        self.quotient += self.step_quotient;
        self.remainder += self.step_remainder;
        if self.remainder >= self.divisor {
            self.remainder -= self.divisor;
            self.quotient += 1;
        }
    }
}

/// One bound's columns of consecutive rows, `[first, last]` as [`column_range`] gives them for the
/// row's position `c(y) = t + y dy` on the bound's axis.
#[derive(Debug, Clone, Copy)]
enum BoundColumns {
    /// The position moves along the row (`step != 0`): `first = -floor(first_n / |step|)` and `last =
    /// floor(last_n / |step|)`, both numerators affine in y.
    Moving {
        first: SteppedQuotient,
        last: SteppedQuotient,
    },
    /// The position is the same along the row: every column or none, as `c(y)` lies in `[lo, hi]`.
    Fixed { c: i64, dy: i64, lo: i64, hi: i64 },
}

impl BoundColumns {
    /// At row 0, for position `t + y dy + x step` and the bound `[lo, hi]`.
    fn new(t: i32, dy: i32, step: i32, lo: i32, hi: i32) -> Self {
        let (t, dy, lo, hi) = (i64::from(t), i64::from(dy), i64::from(lo), i64::from(hi));
        let divisor = i64::from(step).abs();
        match step.signum() {
            // first = ceil((lo - c) / step), last = floor((hi - c) / step).
            1 => Self::Moving {
                first: SteppedQuotient::new(t - lo, dy, divisor),
                last: SteppedQuotient::new(hi - t, -dy, divisor),
            },
            // first = ceil((c - hi) / -step), last = floor((c - lo) / -step).
            -1 => Self::Moving {
                first: SteppedQuotient::new(hi - t, -dy, divisor),
                last: SteppedQuotient::new(t - lo, dy, divisor),
            },
            _ => Self::Fixed { c: t, dy, lo, hi },
        }
    }

    /// This row's columns, then on to the next row.
    #[inline]
    fn next_row(&mut self) -> [i32; 2] {
        match self {
            Self::Moving { first, last } => {
                // Quotients of numerators within 2^31 by a divisor of at least 1 fit i32.
                let columns = [-first.quotient as i32, last.quotient as i32];
                first.advance();
                last.advance();
                columns
            }
            Self::Fixed { c, dy, lo, hi } => {
                let inside = (*lo..=*hi).contains(c);
                *c += *dy;
                if inside { ALL_COLUMNS } else { [1, 0] }
            }
        }
    }
}

/// The columns of each row of a frame that can reach one part (all its [`part_bounds`] at once),
/// from row 0 on, one row per call: the same intervals as [`column_range`] per row and bound, without
/// its two divisions.
struct PartColumns {
    bounds: [BoundColumns; 5],
    count: usize,
}

impl PartColumns {
    fn new(p: &SplatParams, part: &Part) -> Self {
        let (bounds, count) = part_bounds(p, part);
        Self {
            bounds: bounds.map(|(axis, lo, hi)| {
                BoundColumns::new(
                    p.volume_from_image_t[axis],
                    p.volume_from_image_y[axis],
                    p.volume_from_image_x[axis],
                    lo,
                    hi,
                )
            }),
            count,
        }
    }

    #[inline]
    fn next_row(&mut self) -> [i32; 2] {
        let mut columns = ALL_COLUMNS;
        for bound in &mut self.bounds[..self.count] {
            let [first, last] = bound.next_row();
            columns = [columns[0].max(first), columns[1].min(last)];
        }
        columns
    }
}

/// A row of the frame, and its columns that can reach a part ([`PartColumns`]).
#[derive(Debug, Clone, Copy)]
struct PartRow {
    y: i32,
    columns: [i32; 2],
}

/// Pastes a row's pixels that reach `part`'s voxels, in paste order. `voxels` is scratch space.
fn paste_row<S: Sink>(
    p: &SplatParams,
    pixels: &[u8],
    rows: &[RowSegments],
    PartRow {
        y,
        columns: [reach_first, reach_last],
    }: PartRow,
    part: &Part,
    sink: &S,
    voxels: &mut Vec<u32>,
) {
    let w = p.image[0] as i32;
    let row = row_segments(p, rows, y);
    let linear = p.mode[0] == INTERPOLATION_LINEAR;
    let frame_start = p.image[2] as usize * 4;
    // pixel_position(x, y) = t + y * dy + x * dx in wrapping i32 arithmetic; stepping by dx gives the same
    // integers, since wrapping addition is exact modulo 2^32.
    let at_row: [i32; 3] = std::array::from_fn(|a| {
        p.volume_from_image_t[a].wrapping_add(y.wrapping_mul(p.volume_from_image_y[a]))
    });
    let step = [
        p.volume_from_image_x[0],
        p.volume_from_image_x[1],
        p.volume_from_image_x[2],
    ];
    let row_start = y as usize * p.image[0] as usize;
    for [first, last] in row_intervals::<S>(row) {
        let xs = first.max(0).max(reach_first);
        let xe = last.min(w - 1).min(reach_last);
        if xs > xe {
            continue;
        }
        let start: [i32; 3] = std::array::from_fn(|a| at_row[a].wrapping_add(xs.wrapping_mul(step[a])));
        let first_pixel = frame_start + row_start + xs as usize;
        let values = &pixels[first_pixel..=first_pixel + (xe - xs) as usize];
        if linear {
            sink.linear_pixels(p, values, start, step, part);
            continue;
        }
        nearest_voxels(sink.build(), p, part, start, step, values.len(), voxels);
        sink.nearest(p, values, voxels);
    }
}

/// Marks a pixel whose nearest voxel the part does not own.
const OUTSIDE: u32 = u32::MAX;

with_cpu_clones! {
    /// [`nearest_voxels_portable`], compiled as `build` says.
    fn nearest_voxels = nearest_voxels_portable(
        p: &SplatParams,
        part: &Part,
        start: [i32; 3],
        step: [i32; 3],
        n: usize,
        voxels: &mut Vec<u32>,
    );
}

/// The slab index of the nearest voxel of `n` consecutive pixels from fixed-point position `start`,
/// `step` apart ([`OUTSIDE`] where the part does not own it): one pass without branches, which the
/// compiler vectorises.
#[expect(
    clippy::inline_always,
    reason = "the body of both compilations (with_cpu_clones!): the AVX2 clone compiles it only inlined"
)]
#[inline(always)]
fn nearest_voxels_portable(
    p: &SplatParams,
    part: &Part,
    start: [i32; 3],
    step: [i32; 3],
    n: usize,
    voxels: &mut Vec<u32>,
) {
    voxels.clear();
    voxels.resize(n, 0);
    let [nx, ny] = [p.dims[0], p.dims[1]];
    let lo = part.lo.map(|c| c as u32);
    let size: [u32; 3] = std::array::from_fn(|a| (part.hi[a] - part.lo[a]) as u32);
    let z0 = p.slab[0];
    // Stepped rather than multiplied (t * step): the same integers, since wrapping addition is exact
    // modulo 2^32, and a vector add is far cheaper than a 32-bit vector multiply on baseline x86-64.
    let mut at = start.map(|c| c.wrapping_add(FIXED_ONE / 2));
    for out in voxels.iter_mut() {
        let v: [u32; 3] = std::array::from_fn(|a| (at[a] >> 14) as u32);
        for (coordinate, delta) in at.iter_mut().zip(step) {
            *coordinate = coordinate.wrapping_add(delta);
        }
        // Below lo wraps to a large u32, so one comparison per axis checks both ends.
        let inside = (0..3).all(|a| v[a].wrapping_sub(lo[a]) < size[a]);
        let index = ((v[2].wrapping_sub(z0)).wrapping_mul(ny).wrapping_add(v[1]))
            .wrapping_mul(nx)
            .wrapping_add(v[0]);
        *out = if inside { index } else { OUTSIDE };
    }
}

/// The runs of consecutive pixels with the same nearest voxel that the part owns, as (slab index,
/// the run's pixels).
fn owned_runs(voxels: &[u32]) -> impl Iterator<Item = (usize, std::ops::Range<usize>)> + '_ {
    runs_starting_with(voxels, |index| (index != OUTSIDE).then_some(index as usize))
}

/// [`owned_runs`] with each run's voxel state, loaded when the run starts: the load then completes
/// while the run's end is found (which mispredicts once a run), instead of after it, ahead of the
/// run's chain of steps (NN MEAN insertion 1.03-1.10x faster on 2 threads, 1.11-1.29x on one).
fn owned_state_runs<'a>(
    voxels: &'a [u32],
    state: &'a [AtomicU32],
) -> impl Iterator<Item = ((&'a AtomicU32, u32), std::ops::Range<usize>)> + 'a {
    // OUTSIDE is past every slab's end.
    runs_starting_with(voxels, |index| {
        state
            .get(index as usize)
            .map(|cell| (cell, cell.load(Ordering::Relaxed)))
    })
}

/// The runs of consecutive pixels with the same nearest voxel, as (`start(voxel)`, the run's pixels),
/// for the runs whose `start`, called as each run begins, is `Some`.
fn runs_starting_with<'a, T>(
    voxels: &'a [u32],
    mut start: impl FnMut(u32) -> Option<T> + 'a,
) -> impl Iterator<Item = (T, std::ops::Range<usize>)> + 'a {
    let mut t = 0;
    std::iter::from_fn(move || {
        while t < voxels.len() {
            let index = voxels[t];
            let started = start(index);
            let first = t;
            t += 1;
            while t < voxels.len() && voxels[t] == index {
                t += 1;
            }
            if let Some(started) = started {
                return Some((started, first..t));
            }
        }
        None
    })
}

/// The fewest voxel states (16 MiB) of a slab whose row intervals' states may be loaded ahead
/// ([`PasteScratch::loads_ahead`]): smaller slabs mostly stay in the last-level cache, where the extra
/// pass costs more than it saves (PLUS's NN MEAN insertion at 0.5 mm, 6.5 MB of states: 0.9-0.96x with
/// it; at 0.2 mm, 101 MB: 1.2x).
const TOUCH_AHEAD_STATES: usize = 4 << 20;

/// How far (in voxels, at any image corner) a frame may lie from the last one for its voxels to be
/// taken as cached: PLUS's 21 spine phantom frames lie millimetres apart, a sweep at 50 frames/s a
/// fraction of a voxel.
const NEAR_LAST_FRAME: i32 = 2;

/// Loads the states of a row interval's voxels, each independent of the others, before the runs are
/// applied, where the states are not in the cache ([`PasteScratch::loads_ahead`]): a row crosses the
/// volume obliquely, so its voxels lie in lines no hardware prefetcher follows, and the runs' own loads,
/// each behind the previous run's branches, would wait for memory one or two at a time.
#[inline]
fn touch_ahead(voxels: &[u32], state: &[AtomicU32]) {
    let mut folded = 0u32;
    for &index in voxels {
        if let Some(s) = state.get(index as usize) {
            folded ^= s.load(Ordering::Relaxed);
        }
    }
    std::hint::black_box(folded);
}

/// Applies consecutive pixels to their nearest voxels: a row crosses a voxel in one run, several pixels
/// long where pixels are finer than voxels, so a voxel's state is loaded and stored once per run.
fn paste_nearest_runs(
    p: &SplatParams,
    values: &[u8],
    voxels: &[u32],
    state: &[AtomicU32],
    loads_ahead: bool,
) {
    let reject_below = p.mode[2];
    let latest = p.mode[1] != COMPOUNDING_MEAN && p.mode[1] != COMPOUNDING_MAX;
    let counts = p.mode[3] & 1 == 1;
    if latest && !counts {
        paste_nearest_latest(values, voxels, state, reject_below);
        return;
    }
    if loads_ahead {
        touch_ahead(voxels, state);
    }
    let mean = p.mode[1] == COMPOUNDING_MEAN;
    for ((cell, s), pixels) in owned_state_runs(voxels, state) {
        let (mut out, mut acc) = (state_value(s), state_acc(s));
        let run = &values[pixels];
        // MEAN's usual case: nothing rejected and the count stays below PLUS's overflow path for the
        // whole run, so the checks of `mean_nearest` are made once per run.
        let steps = run.len() as u32 - 1;
        if mean && reject_below == 0 && acc.is_multiple_of(256) && acc + 256 * steps <= 65279 {
            let mut k = u64::from(acc / 256);
            let mut running = u64::from(out);
            for &value in run {
                running = mean_step(running, k, u32::from(value));
                k += 1;
            }
            cell.store(pack_state(running as u32, k as u32 * 256), Ordering::Relaxed);
            continue;
        }
        for &value in run {
            let value = u32::from(value);
            if value < reject_below {
                continue;
            }
            if mean {
                mean_nearest(p, &mut out, &mut acc, value);
            } else {
                apply_nearest(p, &mut out, &mut acc, value);
            }
        }
        cell.store(pack_state(out, acc), Ordering::Relaxed);
    }
}

/// LATEST without counts (PLUS's optimised pasters): a voxel's state is its last pixel's value with a
/// full weight, whatever it held before, so every pixel that is not rejected is stored in paste order,
/// and the last store wins, without loading a state or finding runs (whose end mispredicts once a run:
/// a store per pixel costs less).
fn paste_nearest_latest(values: &[u8], voxels: &[u32], state: &[AtomicU32], reject_below: u32) {
    for (&index, &value) in voxels.iter().zip(values) {
        if index != OUTSIDE && u32::from(value) >= reject_below {
            state[index as usize].store(pack_state(u32::from(value), 256), Ordering::Relaxed);
        }
    }
}

/// The cell (lower corner) and fixed-point fraction of a trilinear pixel at `pos`.
#[inline]
fn cell_at(pos: [i32; 3]) -> ([i32; 3], [i32; 3]) {
    (pos.map(|c| c >> 14), pos.map(|c| c & (FIXED_ONE - 1)))
}

/// The corners of the cell at `base` that `part` owns, a bit per corner in PLUS's order: on the cut
/// axis the part owns the cell's lower side, its upper side, or both.
#[inline]
fn owned_corners(part: &Part, base: [i32; 3]) -> u32 {
    let a = part.axis;
    let upper_side = UPPER_SIDE[a];
    let mut owned = 0xFF;
    if base[a] < part.lo[a] || base[a] >= part.hi[a] {
        owned &= upper_side;
    }
    if base[a] + 1 < part.lo[a] || base[a] + 1 >= part.hi[a] {
        owned &= !upper_side;
    }
    owned
}

/// Where the corners of one cell lie in the slab, and which of them a part reads and writes.
struct CellCorners {
    base: [i32; 3],
    /// The corners this part owns inside the slab, a bit per corner in PLUS's order.
    stored: u32,
    /// Each stored corner's slab index.
    index: [usize; 8],
    /// Each corner's slab index less its cell's lower corner's (bit 2 of a corner's number is +x, bit 1
    /// +y, bit 0 +z), worked out once per row interval rather than at every cell.
    offsets: [isize; 8],
}

impl CellCorners {
    /// No cell yet, in the volume of `p`: the first pixel of a row opens one.
    fn none(p: &SplatParams) -> Self {
        let (nx, ny) = (p.dims[0] as isize, p.dims[1] as isize);
        Self {
            base: [i32::MIN; 3],
            stored: 0,
            index: [0; 8],
            offsets: std::array::from_fn(|j| {
                ((j >> 2) & 1) as isize + ((j >> 1) & 1) as isize * nx + (j & 1) as isize * nx * ny
            }),
        }
    }

    /// Makes the cell at `base` this one, calling `visit` with each corner it stores and its slab index.
    #[inline]
    fn locate(&mut self, p: &SplatParams, base: [i32; 3], part: &Part, mut visit: impl FnMut(usize, usize)) {
        let (nx, ny) = (p.dims[0] as isize, p.dims[1] as isize);
        let (z0, z1) = (p.slab[0] as i32, p.slab[1] as i32);
        // Corners with bit 0 clear lie on the cell's lower z plane, the others on its upper one: a cell
        // can straddle the slab's lower or upper plane.
        let lower = if (z0..z1).contains(&base[2]) { 0x55 } else { 0 };
        let upper = if (z0..z1).contains(&(base[2] + 1)) {
            0xAA
        } else {
            0
        };
        self.base = base;
        self.stored = owned_corners(part, base) & (lower | upper);
        // Signed: a cell straddling the slab's lower plane starts one plane below the slab.
        let first = ((base[2] - z0) as isize * ny + base[1] as isize) * nx + base[0] as isize;
        if self.stored == 0xFF {
            // The usual cell, inside the part and the slab: all 8 corners, without the bit loop.
            for (j, (index, &offset)) in self.index.iter_mut().zip(&self.offsets).enumerate() {
                *index = (first + offset) as usize;
                visit(j, *index);
            }
            return;
        }
        let mut corners = self.stored;
        while corners != 0 {
            let j = corners.trailing_zeros() as usize;
            corners &= corners - 1;
            let i = (first + self.offsets[j]) as usize;
            self.index[j] = i;
            visit(j, i);
        }
    }

    /// Calls `apply` with each stored corner of `mask` and its slab index.
    #[inline]
    fn each(&self, mask: u32, mut apply: impl FnMut(usize, usize)) {
        let mut corners = mask & self.stored;
        while corners != 0 {
            let j = corners.trailing_zeros() as usize;
            corners &= corners - 1;
            apply(j, self.index[j]);
        }
    }
}

/// The 8 corner states of one cell in PLUS's running state, held while consecutive pixels of a row
/// fall into it.
struct OpenCell {
    corners: CellCorners,
    /// The corners a pixel changed.
    touched: u32,
    out: [u32; 8],
    acc: [u32; 8],
}

impl OpenCell {
    fn none(p: &SplatParams) -> Self {
        Self {
            corners: CellCorners::none(p),
            touched: 0,
            out: [0; 8],
            acc: [0; 8],
        }
    }

    /// Makes the cell at `base` the open one, reading the states of its corners that `part` owns.
    fn open(&mut self, p: &SplatParams, state: &[AtomicU32], base: [i32; 3], part: &Part) {
        self.touched = 0;
        let (out, acc) = (&mut self.out, &mut self.acc);
        self.corners.locate(p, base, part, |j, i| {
            let s = state[i].load(Ordering::Relaxed);
            out[j] = state_value(s);
            acc[j] = state_acc(s);
        });
    }

    fn store(&self, state: &[AtomicU32]) {
        self.corners.each(self.touched, |j, i| {
            state[i].store(pack_state(self.out[j], self.acc[j]), Ordering::Relaxed);
        });
    }
}

with_cpu_clones! {
    /// [`paste_linear_runs_portable`], compiled as `build` says.
    fn paste_linear_runs = paste_linear_runs_portable(
        p: &SplatParams,
        state: &[AtomicU32],
        values: &[u8],
        start: [i32; 3],
        step: [i32; 3],
        part: &Part,
    );
}

/// Trilinear pixels, from `start` and `step` apart, into PLUS's running state. Consecutive pixels of a
/// row often share a cell (several pixels per voxel at coarse spacings): its 8 corner states are loaded
/// once, updated pixel by pixel in paste order, and stored when the row leaves the cell. A row's
/// positions lie on a line, so it never comes back to a cell it left, and the next cell's corners are
/// loaded after the last one's are stored: every voxel still sees its contributions in PLUS's order.
/// MAXIMUM and LATEST update a corner by a comparison and two selections; MEAN by PLUS's running
/// quotient, a division.
#[expect(
    clippy::inline_always,
    reason = "the body of both compilations (with_cpu_clones!): the AVX2 clone compiles it only inlined"
)]
#[inline(always)]
fn paste_linear_runs_portable(
    p: &SplatParams,
    state: &[AtomicU32],
    values: &[u8],
    start: [i32; 3],
    step: [i32; 3],
    part: &Part,
) {
    let mean = p.mode[1] == COMPOUNDING_MEAN;
    let latest = p.mode[1] != COMPOUNDING_MAX;
    let reject_below = p.mode[2];
    // Updated in place: moving the cell's arrays at every cell would cost more than its updates.
    let mut cell = OpenCell::none(p);
    let mut pos = start;
    for &value in values {
        let here = pos;
        for (coordinate, delta) in pos.iter_mut().zip(step) {
            *coordinate = coordinate.wrapping_add(delta);
        }
        let value = u32::from(value);
        if value < reject_below {
            continue;
        }
        let (base, frac) = cell_at(here);
        if cell.corners.base != base {
            cell.store(state);
            cell.open(p, state, base, part);
        }
        let weights = corner_weights(frac);
        let mut taken = 0u32;
        let corners = weights
            .iter()
            .zip(cell.out.iter_mut().zip(&mut cell.acc))
            .enumerate();
        if mean {
            for (j, (&w, (out, acc))) in corners {
                if w != 0 {
                    apply_linear(p, out, acc, value, w as u32);
                    taken |= 1 << j;
                }
            }
        } else {
            for (j, (&w, (out, acc))) in corners {
                let take = w >= MIN_COMPOUND_WEIGHT && (latest || value > *out);
                if take {
                    *out = value;
                    *acc = (w as u32 * 256 + 8192) >> 14;
                }
                taken |= u32::from(take) << j;
            }
        }
        cell.touched |= taken;
    }
    cell.store(state);
}

/// PLUS's running state: `(value << 16) | accumulation` per voxel, updated in paste order.
struct PlusState<'a> {
    state: &'a [AtomicU32],
    /// See [`PasteScratch::loads_ahead`].
    loads_ahead: bool,
    build: Build,
}

impl Sink for PlusState<'_> {
    const UNION_OF_SEGMENTS: bool = false;

    fn build(&self) -> Build {
        self.build
    }

    fn nearest(&self, p: &SplatParams, values: &[u8], voxels: &[u32]) {
        paste_nearest_runs(p, values, voxels, self.state, self.loads_ahead);
    }

    fn linear_pixels(&self, p: &SplatParams, values: &[u8], start: [i32; 3], step: [i32; 3], part: &Part) {
        paste_linear_runs(self.build, p, self.state, values, start, step, part);
    }
}

/// The order-free MEAN's sums of the `compound_sum` kernel: per voxel the weights (256 a full
/// contribution) and the weighted values, added (or, to take a frame out, subtracted) with wrapping
/// integer arithmetic, so the result is the kernel's whatever the order. Each voxel has one owner, so
/// plain loads and stores replace the kernel's atomic additions, and a nearest run adds its sum once.
struct OrderFreeSums<'a> {
    weighted: &'a [AtomicU32],
    weight: &'a [AtomicU32],
    subtract: bool,
    build: Build,
}

impl OrderFreeSums<'_> {
    #[inline]
    fn add(&self, i: usize, weight: u32, weighted: u32) {
        let (weight, weighted) = if self.subtract {
            (weight.wrapping_neg(), weighted.wrapping_neg())
        } else {
            (weight, weighted)
        };
        let w = &self.weight[i];
        w.store(w.load(Ordering::Relaxed).wrapping_add(weight), Ordering::Relaxed);
        let wv = &self.weighted[i];
        wv.store(
            wv.load(Ordering::Relaxed).wrapping_add(weighted),
            Ordering::Relaxed,
        );
    }
}

impl Sink for OrderFreeSums<'_> {
    const UNION_OF_SEGMENTS: bool = true;

    fn build(&self) -> Build {
        self.build
    }

    fn nearest(&self, p: &SplatParams, values: &[u8], voxels: &[u32]) {
        let reject_below = p.mode[2];
        for (index, pixels) in owned_runs(voxels) {
            let (mut count, mut total) = (0u32, 0u32);
            for &value in &values[pixels] {
                let value = u32::from(value);
                let taken = u32::from(value >= reject_below);
                count += taken;
                total += taken * value;
            }
            if count > 0 {
                self.add(
                    index,
                    count.wrapping_mul(FULL_WEIGHT),
                    total.wrapping_mul(FULL_WEIGHT),
                );
            }
        }
    }

    fn linear_pixels(&self, p: &SplatParams, values: &[u8], start: [i32; 3], step: [i32; 3], part: &Part) {
        sum_linear_runs(self.build, p, self, values, start, step, part);
    }
}

/// The sums of one cell's 8 corners over consecutive pixels of a row, added to the volume's when the
/// row leaves the cell.
struct OpenSums {
    corners: CellCorners,
    weight: [u32; 8],
    weighted: [u32; 8],
}

with_cpu_clones! {
    /// [`sum_linear_runs_portable`], compiled as `build` says.
    fn sum_linear_runs = sum_linear_runs_portable(
        p: &SplatParams,
        sums: &OrderFreeSums<'_>,
        values: &[u8],
        start: [i32; 3],
        step: [i32; 3],
        part: &Part,
    );
}

/// Trilinear pixels, from `start` and `step` apart, into the order-free sums: as
/// [`paste_linear_runs`], a cell's 8 corner sums are kept while the row stays in it and added once
/// when it leaves. Integer sums commute, so they are the kernel's; a zero weight adds nothing, so every
/// corner is added to without a test, which the compiler can vectorise. Its pixel walk repeats
/// [`paste_linear_runs`]'s on purpose: shared as an iterator or as a function taking the per-pixel
/// work as a closure, both loops measured 5-28 % slower.
#[expect(
    clippy::inline_always,
    reason = "the body of both compilations (with_cpu_clones!): the AVX2 clone compiles it only inlined"
)]
#[inline(always)]
fn sum_linear_runs_portable(
    p: &SplatParams,
    sums: &OrderFreeSums<'_>,
    values: &[u8],
    start: [i32; 3],
    step: [i32; 3],
    part: &Part,
) {
    let flush = |cell: &OpenSums| {
        cell.corners.each(0xFF, |j, i| {
            if cell.weight[j] != 0 {
                sums.add(i, cell.weight[j], cell.weighted[j]);
            }
        });
    };
    let reject_below = p.mode[2];
    let mut cell = OpenSums {
        corners: CellCorners::none(p),
        weight: [0; 8],
        weighted: [0; 8],
    };
    let mut pos = start;
    for &value in values {
        let here = pos;
        for (coordinate, delta) in pos.iter_mut().zip(step) {
            *coordinate = coordinate.wrapping_add(delta);
        }
        let value = u32::from(value);
        if value < reject_below {
            continue;
        }
        let (base, frac) = cell_at(here);
        if cell.corners.base != base {
            flush(&cell);
            cell.corners.locate(p, base, part, |_, _| {});
            cell.weight = [0; 8];
            cell.weighted = [0; 8];
        }
        let weights = corner_weights(frac);
        // Whole arrays at a time, which the compiler makes vector operations.
        let w = weights.map(|corner| ((corner * FULL_WEIGHT as i32 + FIXED_ONE / 2) >> 14) as u32);
        cell.weight = std::array::from_fn(|j| cell.weight[j].wrapping_add(w[j]));
        cell.weighted = std::array::from_fn(|j| cell.weighted[j].wrapping_add(w[j].wrapping_mul(value)));
    }
    flush(&cell);
}

/// The corners on the upper side of each axis, as bit masks over PLUS's corner order (bit 2 of a
/// corner's number is its x side, bit 1 its y side, bit 0 its z side).
const UPPER_SIDE: [u32; 3] = [0b1111_0000, 0b1100_1100, 0b1010_1010];

/// `ceil(2^32 / d)` for d in 0..=256 (entry 0 unused): `floor(n / d) = (n * RECIPROCAL[d]) >> 32` for
/// every n < 2^16, since the product's error, below n / 2^32, stays under 1 / d.
static RECIPROCAL: [u64; 257] = {
    let mut table = [0u64; 257];
    let mut d = 1;
    while d <= 256 {
        table[d] = (1u64 << 32).div_ceil(d as u64);
        d += 1;
    }
    table
};

/// [`apply_nearest`] for MEAN without a division: nearest-neighbour contributions weigh 256 each, so a
/// voxel's accumulation is 256 k, and PLUS's `(256 value + out * 256 k) / (256 (k + 1))` is
/// `(value + out k) / (k + 1)`, a quotient below 2^16 by a divisor of at most 256. Written as
/// `(value R + out (k R)) >> 32` with `R = RECIPROCAL[k + 1]` (exact in u64: both terms stay below
/// 2^48), the products that do not involve `out` are off the chain of one voxel's consecutive steps,
/// which is then one multiply, one add and one shift.
#[inline]
fn mean_nearest(p: &SplatParams, out: &mut u32, acc: &mut u32, value: u32) {
    if *acc <= 65279 && acc.is_multiple_of(256) {
        *out = mean_step(u64::from(*out), u64::from(*acc / 256), value) as u32;
        *acc += 256;
    } else {
        apply_nearest(p, out, acc, value);
    }
}

/// One nearest MEAN step from `out` over `k` contributions (`k` < 256): `(value R + out (k R)) >> 32`.
#[inline]
fn mean_step(out: u64, k: u64, value: u32) -> u64 {
    let r = RECIPROCAL[k as usize + 1];
    (u64::from(value) * r + out * (k * r)) >> 32
}

/// Pastes one frame into one slab's states (see the module docs). `pixels` is the frame pool as bytes.
pub fn paste_frame(
    p: &SplatParams,
    pixels: &[u8],
    rows: &[RowSegments],
    state: &[AtomicU32],
    scratch: &mut PasteScratch,
    build: Build,
) {
    paste_frames(std::slice::from_ref(p), pixels, rows, state, scratch, build);
}

/// Pastes frames, in order, into one slab's states (every `frames[i].slab` the same): the same states
/// as [`paste_frame`] one frame after the other, but the batch is cut into parts once, and each part
/// pastes every frame's pixels that reach it without waiting for the other parts between frames.
pub fn paste_frames(
    frames: &[SplatParams],
    pixels: &[u8],
    rows: &[RowSegments],
    state: &[AtomicU32],
    scratch: &mut PasteScratch,
    build: Build,
) {
    let sinks: Vec<(&SplatParams, PlusState)> = frames
        .iter()
        .map(|p| {
            let sink = PlusState {
                state,
                loads_ahead: scratch.loads_ahead(p, state.len()),
                build,
            };
            (p, sink)
        })
        .collect();
    paste_into(&sinks, pixels, rows, scratch);
}

/// Adds one frame to one slab's order-free sums (or takes it out, with the parameters' subtract flag),
/// with the same sums as the `compound_sum` kernel ([`super::compound_sum::compound_sum`]).
pub fn sum_frame(
    p: &SplatParams,
    pixels: &[u8],
    rows: &[RowSegments],
    weighted: &[AtomicU32],
    weight: &[AtomicU32],
    scratch: &mut PasteScratch,
    build: Build,
) {
    let sums = OrderFreeSums {
        weighted,
        weight,
        subtract: p.mode[3] & SUBTRACT_FLAG == SUBTRACT_FLAG,
        build,
    };
    paste_into(&[(p, sums)], pixels, rows, scratch);
}

fn paste_into<S: Sink>(
    frames: &[(&SplatParams, S)],
    pixels: &[u8],
    rows: &[RowSegments],
    scratch: &mut PasteScratch,
) {
    let layers: Vec<(&SplatParams, Option<Layers>)> =
        frames.iter().map(|(p, _)| (*p, frame_layers(p))).collect();
    let Some(parts) = parts_of(&layers, rayon::current_num_threads()) else {
        return;
    };
    scratch.voxels.resize_with(parts.len(), Vec::new);
    parts
        .par_iter()
        .zip(&mut scratch.voxels[..])
        .with_max_len(1)
        .for_each(|(part, voxels)| {
            for ((p, sink), (_, reach)) in frames.iter().zip(&layers) {
                let a = part.axis;
                let Some(reach) = reach else { continue };
                if reach[a].1 < part.lo[a] || reach[a].0 >= part.hi[a] {
                    continue;
                }
                let mut part_columns = PartColumns::new(p, part);
                for y in 0..p.image[1] as i32 {
                    let columns = part_columns.next_row();
                    if columns[0] <= columns[1] {
                        paste_row(p, pixels, rows, PartRow { y, columns }, part, sink, voxels);
                    }
                }
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::SplatParams;

    /// Overlapping row segments (PLUS's two loops when a fan's inner radius cuts less than a pixel of the
    /// row) paste the overlap twice for PLUS's running mean and once for the order-free sums, whose
    /// kernel counts a column in either segment once.
    #[test]
    fn overlapping_segments_count_once_in_the_sums_and_twice_for_plus() {
        let columns =
            |intervals: [[i32; 2]; 3]| -> Vec<i32> { intervals.iter().flat_map(|&[a, b]| a..=b).collect() };
        let overlapping: RowSegments = [2, 9, 5, 12];
        let mut plus = columns(row_intervals::<PlusState<'_>>(overlapping));
        let mut sums = columns(row_intervals::<OrderFreeSums<'_>>(overlapping));
        plus.sort_unstable();
        sums.sort_unstable();
        assert_eq!(plus.len(), 8 + 8, "PLUS pastes columns 5-9 twice");
        assert_eq!(sums, (2..=12).collect::<Vec<_>>(), "each column once");
        // The second segment on both sides of the first, and a first segment that is empty.
        let around: RowSegments = [4, 6, 1, 9];
        let mut sums = columns(row_intervals::<OrderFreeSums<'_>>(around));
        sums.sort_unstable();
        assert_eq!(sums, (1..=9).collect::<Vec<_>>());
        let second_only: RowSegments = [1, 0, 3, 5];
        assert_eq!(
            columns(row_intervals::<OrderFreeSums<'_>>(second_only)),
            vec![3, 4, 5]
        );
    }

    /// In a volume whose states are loaded ahead of the runs (more than [`TOUCH_AHEAD_STATES`]), the
    /// nearest paste still gives PLUS's sequential loop's states, for each compounding rule, with
    /// frames whose rows cross the volume obliquely.
    #[test]
    fn states_loaded_ahead_leave_the_paste_plus_exact() {
        use crate::compound::mask::row_table;
        use crate::compound::params::splat_frame;
        use crate::compound::{CompoundConfig, Compounding, Method};
        use crate::cpu::compound_splat::compound_sequential;
        use nalgebra::{Matrix4, Rotation3, Translation3, Vector3};

        let dims = [256u32, 128, 128];
        let n = dims.iter().map(|&d| d as usize).product::<usize>();
        assert!(
            n >= TOUCH_AHEAD_STATES,
            "the volume must be one whose states are loaded ahead"
        );
        let (w, h) = (200u32, 150u32);
        let pixels: Vec<u8> = (0..w * h)
            .map(|k| ((k * 37 + k / 200 * 11) % 251) as u8)
            .collect();
        let pool = crate::backend::pack_pixels(&pixels);
        let bytes: &[u8] = bytemuck::cast_slice(&pool);
        let poses = [(0.3, 0.2, 0.1), (-0.4, 0.7, 0.2), (1.1, -0.3, 0.5)].map(|(a, b, c)| {
            Translation3::new(60.0, 20.0, 30.0).to_homogeneous()
                * Rotation3::from_euler_angles(a, b, c).to_homogeneous()
                * Matrix4::new_nonuniform_scaling(&Vector3::new(0.4, 0.4, 1.0))
        });
        for compounding in [Compounding::Mean, Compounding::Maximum, Compounding::Latest] {
            let config = CompoundConfig {
                method: Method::Nearest,
                compounding,
                ..CompoundConfig::default()
            };
            let rows = row_table(&config.mask, config.optimization, w, h);
            let mut sequential = vec![0u32; n];
            let parallel: Vec<AtomicU32> = (0..n).map(|_| AtomicU32::new(0)).collect();
            let mut scratch = PasteScratch::default();
            for pose in &poses {
                let Ok(frame) = splat_frame(pose, dims, [w, h, 0, 0], &config) else {
                    panic!("{compounding:?}: a test frame misses the volume");
                };
                let mut p = frame.params;
                p.slab = [0, dims[2], 0, 0];
                compound_sequential(&p, &pool, &rows, &mut sequential);
                paste_frame(&p, bytes, &rows, &parallel, &mut scratch, Build::ForThisCpu);
                assert_eq!(scratch.last_frame.map(|(_, ahead)| ahead), Some(true));
            }
            let touched = sequential.iter().filter(|s| **s != 0).count();
            assert!(touched > 10_000, "{compounding:?}: {touched} voxels touched");
            let differing = sequential
                .iter()
                .zip(&parallel)
                .filter(|(a, b)| **a != b.load(Ordering::Relaxed))
                .count();
            assert_eq!(differing, 0, "{compounding:?}: voxels differing from PLUS's loop");
        }
    }

    /// States are loaded ahead for the first frame and for one that moved more than
    /// [`NEAR_LAST_FRAME`] voxels, not for one that moved less, nor in a slab small enough for the
    /// cache; the same frame in another slab keeps its frame's choice.
    #[test]
    fn states_are_loaded_ahead_for_frames_far_from_the_last() {
        let frame = |shift_voxels: f64| {
            let mut p = SplatParams {
                image: [100, 80, 0, 0],
                ..SplatParams::default()
            };
            let shift = (shift_voxels * f64::from(FIXED_ONE)) as i32;
            p.volume_from_image_t = [40 * FIXED_ONE + shift, 30 * FIXED_ONE, 20 * FIXED_ONE, 0];
            p.volume_from_image_x = [FIXED_ONE / 4, 0, FIXED_ONE / 8, 0];
            p.volume_from_image_y = [0, FIXED_ONE / 4, 0, 0];
            p
        };
        let large = TOUCH_AHEAD_STATES;
        let mut scratch = PasteScratch::default();
        assert!(scratch.loads_ahead(&frame(0.0), large), "the first frame");
        assert!(
            scratch.loads_ahead(&frame(0.0), large),
            "the same frame, another slab"
        );
        assert!(!scratch.loads_ahead(&frame(0.5), large), "half a voxel on");
        assert!(
            !scratch.loads_ahead(&frame(0.5), large),
            "the same frame, another slab"
        );
        assert!(!scratch.loads_ahead(&frame(2.0), large), "1.5 voxels on");
        assert!(scratch.loads_ahead(&frame(5.0), large), "3 voxels on");
        assert!(
            !scratch.loads_ahead(&frame(50.0), large - 1),
            "a slab small enough for the cache"
        );
    }

    /// Row by row, the stepped columns of a bound are [`column_range`]'s, for moving and fixed
    /// positions, steps of either sign and rows whose numerators cross zero.
    #[test]
    fn stepped_columns_equal_column_range_row_by_row() {
        use crate::cpu::splat_common::column_range;
        // A small deterministic generator: the cases must not depend on a seed to be reproducible.
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut draw = |range: i32| {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((state >> 33) as i64 % (2 * i64::from(range) + 1) - i64::from(range)) as i32
        };
        let mut mismatches = 0;
        let mut rows = 0;
        for case in 0..4000 {
            let t = draw(40 * FIXED_ONE);
            let dy = draw(FIXED_ONE / 2);
            // Every tenth case a position fixed along the row; small steps too.
            let step = if case % 10 == 0 {
                0
            } else {
                draw(if case % 3 == 0 { 40 } else { FIXED_ONE })
            };
            let lo = draw(30 * FIXED_ONE);
            let hi = lo + draw(20 * FIXED_ONE).abs();
            let mut bound = BoundColumns::new(t, dy, step, lo, hi);
            for y in 0..300 {
                let c = t + y * dy;
                mismatches += u32::from(bound.next_row() != column_range(c, step, lo, hi));
                rows += 1;
            }
        }
        assert_eq!(mismatches, 0, "rows whose stepped columns differ, of {rows}");
    }

    /// Every (running mean, count, value) a nearest-neighbour MEAN voxel can hold gives PLUS's quotient.
    #[test]
    fn division_free_mean_equals_plus_division() {
        let p = SplatParams {
            mode: [0, COMPOUNDING_MEAN, 0, 0],
            ..SplatParams::default()
        };
        let mut mismatches = 0u32;
        for k in 0..=255u32 {
            for start in 0..=255u32 {
                for value in 0..=255u32 {
                    let (mut out, mut acc) = (start, k * 256);
                    let (mut expected_out, mut expected_acc) = (start, k * 256);
                    mean_nearest(&p, &mut out, &mut acc, value);
                    apply_nearest(&p, &mut expected_out, &mut expected_acc, value);
                    mismatches += u32::from(out != expected_out || acc != expected_acc);
                }
            }
        }
        assert_eq!(mismatches, 0, "grey levels differing from PLUS's division");
    }
}
