//! Where a B-mode frame has signal, and the frame smoothed over its signal only.
//!
//! A column that does not couple is black from top to bottom, and the black below the block runs from
//! the block's bottom to the last row. Neither is dark tissue: [`signal_mask`] marks them, and
//! [`smooth_over_signal`] averages only pixels with signal, so their black does not bleed into the
//! tissue next to them and join a lumen to the image border.

/// Per pixel (row-major): whether it lies between the first and the last pixel of its column that is
/// brighter than `no_signal_level`. A column with no such pixel has no signal at all.
pub fn signal_mask(pixels: &[u8], width: usize, height: usize, no_signal_level: u8, mask: &mut Vec<bool>) {
    mask.clear();
    mask.resize(width * height, false);
    for column in 0..width {
        let lit = |row: usize| pixels[row * width + column] > no_signal_level;
        let Some(first) = (0..height).find(|&row| lit(row)) else {
            continue;
        };
        let last = (first..height).rev().find(|&row| lit(row)).unwrap_or(first);
        for row in first..=last {
            mask[row * width + column] = true;
        }
    }
}

/// Scratch sums of the separable box filter, kept between frames so that a frame costs no allocation.
#[derive(Debug, Default, Clone)]
pub struct SmoothingScratch {
    // 64 bits: a box as large as a 65536 x 65536 frame would overflow 32-bit sums of grey levels.
    row_sums: Vec<u64>,
    row_counts: Vec<u64>,
    column_sums: Vec<u64>,
    column_counts: Vec<u64>,
}

/// The mean grey level of the signal pixels in the `(2 rx + 1) x (2 ry + 1)` box around each pixel
/// (normalised convolution), 0 where the box holds no signal. Written into `smoothed` (row-major).
pub fn smooth_over_signal(
    pixels: &[u8],
    signal: &[bool],
    width: usize,
    height: usize,
    radius_px: [usize; 2],
    scratch: &mut SmoothingScratch,
    smoothed: &mut Vec<f32>,
) {
    let n = width * height;
    let rx = radius_px[0].min(width);
    let ry = radius_px[1].min(height);
    scratch.row_sums.clear();
    scratch.row_sums.resize(n, 0);
    scratch.row_counts.clear();
    scratch.row_counts.resize(n, 0);
    // Horizontal running sums over [c - rx, c + rx], clipped to the row.
    for row in 0..height {
        let base = row * width;
        let value = |c: usize| {
            if signal[base + c] {
                (u64::from(pixels[base + c]), 1)
            } else {
                (0, 0)
            }
        };
        let (mut sum, mut count) = (0u64, 0u64);
        for c in 0..rx.min(width) {
            let (v, k) = value(c);
            sum += v;
            count += k;
        }
        for c in 0..width {
            if c + rx < width {
                let (v, k) = value(c + rx);
                sum += v;
                count += k;
            }
            if c > rx {
                let (v, k) = value(c - rx - 1);
                sum -= v;
                count -= k;
            }
            scratch.row_sums[base + c] = sum;
            scratch.row_counts[base + c] = count;
        }
    }
    // Vertical running sums of the horizontal sums, one accumulator per column, walking down the rows
    // so that every access is sequential.
    scratch.column_sums.clear();
    scratch.column_sums.resize(width, 0);
    scratch.column_counts.clear();
    scratch.column_counts.resize(width, 0);
    for row in 0..ry.min(height) {
        let base = row * width;
        for c in 0..width {
            scratch.column_sums[c] += scratch.row_sums[base + c];
            scratch.column_counts[c] += scratch.row_counts[base + c];
        }
    }
    smoothed.clear();
    smoothed.resize(n, 0.0);
    for row in 0..height {
        if row + ry < height {
            let base = (row + ry) * width;
            for c in 0..width {
                scratch.column_sums[c] += scratch.row_sums[base + c];
                scratch.column_counts[c] += scratch.row_counts[base + c];
            }
        }
        if row > ry {
            let base = (row - ry - 1) * width;
            for c in 0..width {
                scratch.column_sums[c] -= scratch.row_sums[base + c];
                scratch.column_counts[c] -= scratch.row_counts[base + c];
            }
        }
        let out = &mut smoothed[row * width..(row + 1) * width];
        for (c, value) in out.iter_mut().enumerate() {
            let count = scratch.column_counts[c];
            if count > 0 {
                *value = scratch.column_sums[c] as f32 / count as f32;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_box_mean_matches_a_direct_sum_and_ignores_pixels_without_signal() {
        let (width, height) = (13, 9);
        let pixels: Vec<u8> = (0..width * height).map(|i| ((i * 37) % 251) as u8).collect();
        let signal: Vec<bool> = (0..width * height).map(|i| i % 7 != 3).collect();
        let mut smoothed = Vec::new();
        let radius = [2, 1];
        smooth_over_signal(
            &pixels,
            &signal,
            width,
            height,
            radius,
            &mut SmoothingScratch::default(),
            &mut smoothed,
        );
        let mut worst = 0.0f64;
        for row in 0..height {
            for column in 0..width {
                let (mut sum, mut count) = (0.0, 0.0);
                for r in row.saturating_sub(radius[1])..=(row + radius[1]).min(height - 1) {
                    for c in column.saturating_sub(radius[0])..=(column + radius[0]).min(width - 1) {
                        if signal[r * width + c] {
                            sum += f64::from(pixels[r * width + c]);
                            count += 1.0;
                        }
                    }
                }
                let direct = if count > 0.0 { sum / count } else { 0.0 };
                worst = worst.max((direct - f64::from(smoothed[row * width + column])).abs());
            }
        }
        assert!(worst < 1e-3, "largest difference to the direct box mean {worst}");
    }

    #[test]
    fn columns_without_signal_and_the_black_below_the_block_are_not_signal() {
        let (width, height) = (4, 6);
        // Column 0: nothing; column 1: signal in rows 1..=3 with a black pixel (a lumen) at row 2;
        // columns 2 and 3: signal down to row 5.
        let mut pixels = vec![0u8; width * height];
        for (row, value) in [(1, 80), (3, 90)] {
            pixels[row * width + 1] = value;
        }
        for row in 0..height {
            pixels[row * width + 2] = 100;
            pixels[row * width + 3] = 100;
        }
        let mut mask = Vec::new();
        signal_mask(&pixels, width, height, 0, &mut mask);
        let column = |c: usize| (0..height).map(|r| mask[r * width + c]).collect::<Vec<_>>();
        assert_eq!(column(0), vec![false; height]);
        assert_eq!(column(1), vec![false, true, true, true, false, false]);
        assert_eq!(column(2), vec![true; height]);
    }
}
