//! YCrCb planes of the part of the colour image around the line, and the skin-colour region of
//! interest (the paper's ROI from the Cb/Cr values along the segment between the end markers).
//!
//! OpenCV's `COLOR_RGB2YCrCb` (BT.601, full range), so thresholds carry over from the paper:
//! `Y = 0.299 R + 0.587 G + 0.114 B`, `Cr = 0.713 (R - Y) + 128`, `Cb = 0.564 (B - Y) + 128`.
//! The grey image of the paper's second boundary test is Y.

use image::RgbImage;
use nalgebra::Point2;

/// Which plane to read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    /// Luma (the grey image).
    Luma,
    /// Red-difference chroma.
    Cr,
    /// Blue-difference chroma.
    Cb,
}

/// The Y, Cr, Cb planes of a rectangle of the colour image.
#[derive(Debug, Clone)]
pub struct ChromaPlanes {
    col0: i64,
    row0: i64,
    width: usize,
    height: usize,
    luma: Vec<f32>,
    cr: Vec<f32>,
    cb: Vec<f32>,
}

impl ChromaPlanes {
    /// Converts the pixels `col0..=col1`, `row0..=row1` (clamped to the image).
    pub fn new(rgb: &RgbImage, col0: i64, row0: i64, col1: i64, row1: i64) -> Self {
        let (w, h) = (i64::from(rgb.width()), i64::from(rgb.height()));
        let (col0, row0) = (col0.clamp(0, w - 1), row0.clamp(0, h - 1));
        let (col1, row1) = (col1.clamp(col0, w - 1), row1.clamp(row0, h - 1));
        let width = (col1 - col0 + 1) as usize;
        let height = (row1 - row0 + 1) as usize;
        let mut luma = Vec::with_capacity(width * height);
        let mut cr = Vec::with_capacity(width * height);
        let mut cb = Vec::with_capacity(width * height);
        let raw = rgb.as_raw();
        let stride = rgb.width() as usize * 3;
        for row in row0..=row1 {
            let start = row as usize * stride + col0 as usize * 3;
            for px in raw[start..start + width * 3].chunks_exact(3) {
                let (r, g, b) = (f32::from(px[0]), f32::from(px[1]), f32::from(px[2]));
                let y = 0.299 * r + 0.587 * g + 0.114 * b;
                luma.push(y);
                cr.push(0.713 * (r - y) + 128.0);
                cb.push(0.564 * (b - y) + 128.0);
            }
        }
        Self {
            col0,
            row0,
            width,
            height,
            luma,
            cr,
            cb,
        }
    }

    fn plane(&self, channel: Channel) -> &[f32] {
        match channel {
            Channel::Luma => &self.luma,
            Channel::Cr => &self.cr,
            Channel::Cb => &self.cb,
        }
    }

    /// The value at pixel `(col, row)` of the image; `None` outside the converted rectangle.
    pub fn at(&self, channel: Channel, col: i64, row: i64) -> Option<f32> {
        let (c, r) = (col - self.col0, row - self.row0);
        if c < 0 || r < 0 || c as usize >= self.width || r as usize >= self.height {
            return None;
        }
        Some(self.plane(channel)[r as usize * self.width + c as usize])
    }

    /// The value at the nearest pixel.
    pub fn nearest(&self, channel: Channel, p: Point2<f64>) -> Option<f32> {
        self.at(channel, p.x.round() as i64, p.y.round() as i64)
    }

    /// Bilinear interpolation at a sub-pixel position; `None` outside.
    pub fn sample(&self, channel: Channel, p: Point2<f64>) -> Option<f32> {
        let (x, y) = (p.x - self.col0 as f64, p.y - self.row0 as f64);
        if x < 0.0 || y < 0.0 || x > (self.width - 1) as f64 || y > (self.height - 1) as f64 {
            return None;
        }
        let (c, r) = (x.floor() as usize, y.floor() as usize);
        let (c1, r1) = ((c + 1).min(self.width - 1), (r + 1).min(self.height - 1));
        let (fx, fy) = ((x - c as f64) as f32, (y - r as f64) as f32);
        let plane = self.plane(channel);
        let top = plane[r * self.width + c] * (1.0 - fx) + plane[r * self.width + c1] * fx;
        let bottom = plane[r1 * self.width + c] * (1.0 - fx) + plane[r1 * self.width + c1] * fx;
        Some(top * (1.0 - fy) + bottom * fy)
    }
}

/// The skin-colour region of interest: pixels of skin chroma (Cb and Cr within the skin's spread along
/// the marker segment) and the ink on the skin (redder than the skin's spread, any Cb: the ink is the
/// Cr maximum, and darker than skin, which moves its Cb).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ChromaRoi {
    /// Accepted Cb range.
    pub cb_range: (f32, f32),
    /// Lowest accepted Cr.
    pub cr_min: f32,
    /// Median Cr of the skin along the marker segment.
    pub skin_cr: f32,
    /// Median Cb of the skin along the marker segment.
    pub skin_cb: f32,
    /// Pixels at least this red are ink whatever their Cb.
    pub ink_cr_min: f32,
}

fn percentile(sorted: &[f32], q: f64) -> f32 {
    let index = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[index]
}

impl ChromaRoi {
    /// The ROI from samples along the segment between the end markers (`samples` are `(cr, cb)`),
    /// widened by `margin`: quartiles plus 1.5 IQR (robust to the ink crossings and a partial
    /// occlusion of the segment); `None` for fewer than 8 samples.
    pub fn from_segment_samples(samples: &[(f32, f32)], margin: f32) -> Option<Self> {
        if samples.len() < 8 {
            return None;
        }
        let mut cr: Vec<f32> = samples.iter().map(|s| s.0).collect();
        let mut cb: Vec<f32> = samples.iter().map(|s| s.1).collect();
        cr.sort_by(f32::total_cmp);
        cb.sort_by(f32::total_cmp);
        let (cr_q1, cr_med, cr_q3) = (percentile(&cr, 0.25), percentile(&cr, 0.5), percentile(&cr, 0.75));
        let (cb_q1, cb_med, cb_q3) = (percentile(&cb, 0.25), percentile(&cb, 0.5), percentile(&cb, 0.75));
        let cb_spread = 1.5 * (cb_q3 - cb_q1) + margin;
        Some(Self {
            cb_range: (cb_q1 - cb_spread, cb_q3 + cb_spread),
            cr_min: cr_q1 - 1.5 * (cr_q3 - cr_q1) - margin,
            ink_cr_min: cr_q3 + 1.5 * (cr_q3 - cr_q1) + margin,
            skin_cr: cr_med,
            skin_cb: cb_med,
        })
    }

    /// Whether a pixel's chroma belongs to the skin or the ink on it: skin chroma, or redder than the
    /// skin by more than its spread (ink is darker than skin, so its Cb may leave the skin's range).
    pub fn contains(&self, cr: f32, cb: f32) -> bool {
        let skin_cb = cb >= self.cb_range.0 && cb <= self.cb_range.1;
        cr >= self.cr_min && (skin_cb || cr >= self.ink_cr_min)
    }

    /// The Cr at `p` if the pixel is inside the ROI (bilinear), else `None`.
    pub fn cr_at(&self, planes: &ChromaPlanes, p: Point2<f64>) -> Option<f32> {
        let cr = planes.sample(Channel::Cr, p)?;
        let cb = planes.sample(Channel::Cb, p)?;
        self.contains(cr, cb).then_some(cr)
    }

    /// The Cr at the nearest pixel of `p` if inside the ROI.
    pub fn cr_nearest(&self, planes: &ChromaPlanes, p: Point2<f64>) -> Option<f32> {
        let cr = planes.nearest(Channel::Cr, p)?;
        let cb = planes.nearest(Channel::Cb, p)?;
        self.contains(cr, cb).then_some(cr)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conversion_matches_opencv_for_pure_colours() {
        let mut rgb = RgbImage::new(3, 1);
        rgb.put_pixel(0, 0, image::Rgb([255, 0, 0]));
        rgb.put_pixel(1, 0, image::Rgb([0, 0, 255]));
        rgb.put_pixel(2, 0, image::Rgb([128, 128, 128]));
        let planes = ChromaPlanes::new(&rgb, 0, 0, 2, 0);
        // OpenCV (which then saturates to u8): red -> (Y, Cr, Cb) = (76, 255, 85); blue -> (29, 107, 255).
        let expect = [(76.2, 255.4, 85.0), (29.1, 107.3, 255.4), (128.0, 128.0, 128.0)];
        for (col, (y, cr, cb)) in expect.iter().enumerate() {
            let c = col as i64;
            assert!((planes.at(Channel::Luma, c, 0).expect("in") - y).abs() < 0.5);
            assert!((planes.at(Channel::Cr, c, 0).expect("in") - cr).abs() < 0.5);
            assert!((planes.at(Channel::Cb, c, 0).expect("in") - cb).abs() < 0.5);
        }
        assert!(planes.sample(Channel::Cr, Point2::new(0.5, 0.0)).is_some());
        assert!(planes.sample(Channel::Cr, Point2::new(2.5, 0.0)).is_none());
    }
}
