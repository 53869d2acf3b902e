//! The pixel mask of a frame as a per-row table: which columns of each image row are pasted, and in
//! which order, exactly as PLUS's slice paster decides it.
//!
//! PLUS's optimised paster (`vtkOptimizedInsertSlice`) clips every image row to one column interval:
//! the clip rectangle, the two fan edges (with a 1-pixel margin), the outer fan radius, minus a middle
//! interval inside the inner radius. All of that is independent of the frame's pose, so it is computed
//! once per image size on the host, in f64 with PLUS's own floor, and shared by both backends. What
//! depends on the pose (whether a pixel lands inside the volume) is tested per pixel by the kernels.
//!
//! A row is two segments `a` then `b`, pasted in that order. PLUS pastes a pixel twice where the inner
//! radius cuts a row by less than a pixel (its two loops overlap); the table keeps that: `b` may start
//! before `a` ends.
//!
//! ```text
//!   row y:  ....[a0 ......... a1]   [b0 ......... b1]....     (columns, MF image)
//!                      fan apex ^ inner radius skipped
//! ```

use super::config::{PixelMask, PlusOptimization};

/// Segment of one row: columns `start..=end` (empty when `start > end`).
pub type Segment = [i32; 2];

/// One row: segment `a`, then segment `b`. Laid out as `vec4<i32>(a0, a1, b0, b1)` in the kernels.
pub type RowSegments = [i32; 4];

const EMPTY: Segment = [0, -1];

/// PLUS's `igsioMath::Floor` (x86-64 build): `floor(x + 2^-17)` after rounding to the 2^-16 grid of the
/// magic constant. Reproduced bit for bit so that fan edges land on the same pixel.
pub fn plus_floor(x: f64) -> i32 {
    let shifted = x + (103_079_215_104.0 + 7.629_394_531_25e-6);
    ((shifted as i64) - 103_079_215_104) as i32
}

/// PLUS's `GetClipExtent` for an image with origin 0 and spacing 1: inclusive `[x0, x1, y0, y1]`.
pub fn clip_extent(mask: &PixelMask, width: u32, height: u32) -> [i32; 4] {
    let (w, h) = (width as i32, height as i32);
    let (origin, size) = match mask.effective_clip() {
        Some((o, s)) => (
            [f64::from(o[0]), f64::from(o[1])],
            [f64::from(s[0]), f64::from(s[1])],
        ),
        // PLUS passes the image extent itself (size = last index) when there is no rectangle.
        None => ([0.0, 0.0], [f64::from(w - 1), f64::from(h - 1)]),
    };
    let axis = |o: f64, s: f64, max: i32| -> [i32; 2] {
        let mut a = o.ceil() as i32;
        let mut b = (o + s).floor() as i32;
        if a > b {
            std::mem::swap(&mut a, &mut b);
        }
        a = a.max(0);
        b = b.min(max);
        if a > b { [0, -1] } else { [a, b] }
    };
    let x = axis(origin[0], size[0], w - 1);
    let y = axis(origin[1], size[1], h - 1);
    [x[0], x[1], y[0], y[1]]
}

/// The row table of an image of `width` x `height` pixels.
pub fn row_table(
    mask: &PixelMask,
    optimization: PlusOptimization,
    width: u32,
    height: u32,
) -> Vec<RowSegments> {
    match optimization {
        PlusOptimization::Full | PlusOptimization::Partial => optimized_rows(mask, width, height),
        PlusOptimization::None => unoptimized_rows(mask, width, height),
    }
}

fn fan_ratios(angles_deg: [f64; 2]) -> (f64, f64) {
    // Image spacing is 1, so the pixel aspect ratio is 1.
    let mut left = angles_deg[0].to_radians().tan();
    let mut right = angles_deg[1].to_radians().tan();
    if left > right {
        std::mem::swap(&mut left, &mut right);
    }
    (left, right)
}

fn optimized_rows(mask: &PixelMask, width: u32, height: u32) -> Vec<RowSegments> {
    let clip = clip_extent(mask, width, height);
    let fan = mask.effective_fan();
    let last_column = width as i32 - 1;
    (0..height as i32)
        .map(|row| {
            let mut start = 0;
            let mut end = last_column;
            let mut skip: Option<Segment> = None;
            if let Some(fan) = fan {
                let (left, right) = fan_ratios(fan.angles_deg);
                let fo = fan.origin_px;
                let y = f64::from(row) - fo[1];
                start = start.max(-plus_floor(-(left * y + fo[0] + 1.0)));
                end = end.min(plus_floor(right * y + fo[0] - 1.0));
                let squared_depth = y * y;
                let dx_stop = fan.radius_stop_px * fan.radius_stop_px - squared_depth;
                if dx_stop < 0.0 {
                    start = 0;
                    end = -1;
                } else {
                    let d = dx_stop.sqrt();
                    start = start.max(-plus_floor(-(fo[0] - d + 1.0)));
                    end = end.min(plus_floor(fo[0] + d - 1.0));
                    let dx_start = fan.radius_start_px * fan.radius_start_px - squared_depth;
                    if dx_start > 0.0 {
                        let d = dx_start.sqrt();
                        skip = Some([-plus_floor(-(fo[0] - d + 1.0)), plus_floor(fo[0] + d - 1.0)]);
                    }
                }
            }
            start = start.max(clip[0]);
            end = end.min(clip[1]);
            if start > end || row < clip[2] || row > clip[3] {
                return [EMPTY[0], EMPTY[1], EMPTY[0], EMPTY[1]];
            }
            match skip {
                None => [start, end, EMPTY[0], EMPTY[1]],
                Some([skip_start, skip_end]) => {
                    if skip_start < start {
                        if start < skip_end + 1 {
                            start = skip_end + 1;
                        }
                        [start, end, EMPTY[0], EMPTY[1]]
                    } else if skip_end > end {
                        if end > skip_start - 1 {
                            end = skip_start - 1;
                        }
                        [start, end, EMPTY[0], EMPTY[1]]
                    } else {
                        // PLUS's two loops: start..skip_start-1, then skip_end+1..end (they overlap when
                        // the inner radius cuts less than a pixel of the row).
                        [start, skip_start - 1, skip_end + 1, end]
                    }
                }
            }
        })
        .collect()
}

fn unoptimized_rows(mask: &PixelMask, width: u32, height: u32) -> Vec<RowSegments> {
    let clip = clip_extent(mask, width, height);
    let fan = mask.effective_fan();
    (0..height as i32)
        .map(|row| {
            let inside = |column: i32| -> bool {
                if column < clip[0] || column > clip[1] || row < clip[2] || row > clip[3] {
                    return false;
                }
                let Some(fan) = fan else { return true };
                let (left, right) = fan_ratios(fan.angles_deg);
                let x = f64::from(column) - fan.origin_px[0];
                let y = f64::from(row) - fan.origin_px[1];
                if y < 0.0 || x / y < left || x / y > right {
                    return false;
                }
                let d2 = x * x + y * y;
                !(d2 < fan.radius_start_px * fan.radius_start_px
                    || d2 > fan.radius_stop_px * fan.radius_stop_px)
            };
            // The per-pixel test of PLUS's unoptimised paster gives at most two runs per row (a fan
            // sector minus the inner disc); collect them.
            let mut runs: Vec<Segment> = Vec::new();
            let mut current: Option<i32> = None;
            for column in 0..=width as i32 {
                let inside_here = column < width as i32 && inside(column);
                match (inside_here, current) {
                    (true, None) => current = Some(column),
                    (false, Some(begin)) => {
                        runs.push([begin, column - 1]);
                        current = None;
                    }
                    _ => {}
                }
            }
            let a = runs.first().copied().unwrap_or(EMPTY);
            // A fan sector minus a disc cannot make more than two runs; merge defensively if it did.
            let b = match runs.len() {
                0 | 1 => EMPTY,
                2 => runs[1],
                _ => [runs[1][0], runs[runs.len() - 1][1]],
            };
            [a[0], a[1], b[0], b[1]]
        })
        .collect()
}

/// Whether column `x` is in a row (either segment).
pub fn row_contains(row: &RowSegments, x: i32) -> bool {
    (x >= row[0] && x <= row[1]) || (x >= row[2] && x <= row[3])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::compound::config::FanMask;

    #[test]
    fn plus_floor_matches_floor_away_from_integers_and_rounds_up_just_below() {
        assert_eq!(plus_floor(2.5), 2);
        assert_eq!(plus_floor(-2.5), -3);
        assert_eq!(plus_floor(3.0), 3);
        // PLUS adds 2^-17 before flooring: a value 1e-6 below an integer floors to that integer.
        assert_eq!(plus_floor(3.0 - 1e-6), 3);
        assert_eq!(plus_floor(3.0 - 1e-4), 2);
    }

    #[test]
    fn full_image_without_clip_or_fan_is_every_pixel() {
        let rows = row_table(&PixelMask::default(), PlusOptimization::Full, 20, 10);
        assert_eq!(rows.len(), 10);
        assert!(rows.iter().all(|r| r[0] == 0 && r[1] == 19 && r[2] > r[3]));
    }

    #[test]
    fn clip_rectangle_is_inclusive_of_origin_plus_size_like_plus() {
        let mask = PixelMask {
            clip_rectangle: Some(([2, 3], [5, 4])),
            ..PixelMask::default()
        };
        let rows = row_table(&mask, PlusOptimization::Full, 20, 10);
        // PLUS: x in [ceil(2), floor(2+5)] = [2, 7], rows [3, 7].
        assert_eq!(rows[3], [2, 7, 0, -1]);
        assert_eq!(rows[7], [2, 7, 0, -1]);
        assert!(rows[2][0] > rows[2][1] && rows[8][0] > rows[8][1]);
    }

    #[test]
    fn fan_rows_are_symmetric_and_skip_the_inner_radius() {
        let mask = PixelMask {
            fan: Some(FanMask {
                angles_deg: [-45.0, 45.0],
                origin_px: [50.0, 0.0],
                radius_start_px: 10.0,
                radius_stop_px: 40.0,
            }),
            ..PixelMask::default()
        };
        let rows = row_table(&mask, PlusOptimization::Full, 101, 60);
        // Row 5: the fan is only +-5 px wide there, all of it inside the 10 px inner radius: empty.
        let r = rows[5];
        assert!(!(40..=60).any(|x| row_contains(&r, x)), "row 5: {r:?}");
        // Row 8: +-8 px wide (less the 1 px margin) and the inner circle reaches sqrt(10^2 - 8^2) = 6 px:
        // two short segments left and right of the apex column, the middle skipped.
        let r = rows[8];
        assert!(r[0] <= r[1] && r[2] <= r[3], "row 8 has two segments: {r:?}");
        assert!(
            r[0] >= 42 && r[1] <= 44 && r[2] >= 56 && r[3] <= 58,
            "row 8: {r:?}"
        );
        assert!(!row_contains(&r, 50));
        // Row 20 (depth 20): |x - 50| <= 19 from the 45-degree edges with the 1-pixel margin.
        assert_eq!(rows[20], [31, 69, 0, -1]);
        // Beyond the outer radius: empty.
        assert!(rows[45][0] > rows[45][1] && rows[45][2] > rows[45][3]);
        // The unoptimised per-pixel test has no margin, but at exactly 45 degrees tan() rounds below 1
        // (as in PLUS's C++), so the edge pixels |x - 50| = 20 fail `x / y >= left` there too.
        let rows_none = row_table(&mask, PlusOptimization::None, 101, 60);
        assert_eq!(rows_none[20], [31, 69, 0, -1]);
        // Where an edge falls between pixels (+-30 degrees, row 20: edges at 50 +- 11.55 px) the
        // unoptimised test is one pixel wider on each side than the optimised one with its margin.
        let narrow = PixelMask {
            fan: Some(FanMask {
                angles_deg: [-30.0, 30.0],
                origin_px: [50.0, 0.0],
                radius_start_px: 10.0,
                radius_stop_px: 40.0,
            }),
            ..PixelMask::default()
        };
        assert_eq!(
            row_table(&narrow, PlusOptimization::Full, 101, 60)[20],
            [40, 60, 0, -1]
        );
        assert_eq!(
            row_table(&narrow, PlusOptimization::None, 101, 60)[20],
            [39, 61, 0, -1]
        );
    }
}
