//! Synthetic B-mode frames with a known lumen: the vessel segmenter's tests and benchmark scenes.
//!
//! The pipeline cannot use the digital twin (drivers sit above it), so this draws the same kind of
//! frame the twin's probe gives, with the twin's log compression: gel of unit backscatter, dark
//! discs (lumens) with a bright wall ring, Rayleigh speckle with a grain of about two pixels, depth
//! attenuation, columns that do not couple (all 0) and rows below the block (all 0).
//!
//! ```text
//!   image: column c (lateral), row r (depth), pixel (c, r) samples the point at its centre
//!   grey = (20 log10(echo * speckle) - attenuation(r) - floor_db) * 255 / dynamic_range_db
//! ```
//!
//! The truth mask holds 255 where a pixel centre lies inside a disc and the pixel has signal, the
//! same rule as the twin's `render_lumen_mask`.

use std::ops::Range;

use marus_engine::GrayImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A vessel cross-section in the frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LumenDisc {
    /// Centre (column, row), pixels.
    pub centre_px: [f64; 2],
    /// Lumen radius, pixels.
    pub radius_px: f64,
    /// Thickness of the bright wall around the lumen, pixels.
    pub wall_px: f64,
}

/// What a synthetic B-mode frame shows.
#[derive(Debug, Clone, PartialEq)]
pub struct BmodeScene {
    /// Columns.
    pub columns: u32,
    /// Rows.
    pub rows: u32,
    /// The lumens.
    pub discs: Vec<LumenDisc>,
    /// Column ranges without contact: no signal at all.
    pub uncoupled_columns: Vec<Range<u32>>,
    /// Rows from this one down lie below the block: no signal. `None`: the block fills the depth.
    pub block_bottom_row: Option<u32>,
    /// Backscatter of the gel (the twin's 1.0).
    pub tissue_echo: f64,
    /// Backscatter inside a lumen (the twin's 0.02).
    pub lumen_echo: f64,
    /// Backscatter of the wall (the twin's 2.5).
    pub wall_echo: f64,
    /// Attenuation left after time-gain compensation, dB per row (the twin's 0.1 dB/mm at 0.25 mm).
    pub attenuation_db_per_row: f64,
    /// Displayed dynamic range, dB (the twin's 50).
    pub dynamic_range_db: f64,
    /// Amplitude shown as white, dB relative to unit backscatter (the twin's 24).
    pub white_level_db: f64,
}

impl BmodeScene {
    /// The twin's 150 x 200 frame (0.25 mm pixels, 37.5 mm x 50 mm) with its acoustic defaults and
    /// one 3 mm vessel (12 pixels) with its 0.6 mm wall (2.4 pixels), 25 mm deep in the middle.
    pub fn twin_like() -> Self {
        Self {
            columns: 150,
            rows: 200,
            discs: vec![LumenDisc {
                centre_px: [74.5, 100.0],
                radius_px: 12.0,
                wall_px: 2.4,
            }],
            uncoupled_columns: Vec::new(),
            block_bottom_row: None,
            tissue_echo: 1.0,
            lumen_echo: 0.02,
            wall_echo: 2.5,
            attenuation_db_per_row: 0.025,
            dynamic_range_db: 50.0,
            white_level_db: 24.0,
        }
    }

    fn has_signal(&self, column: u32, row: u32) -> bool {
        !self.uncoupled_columns.iter().any(|r| r.contains(&column))
            && self.block_bottom_row.is_none_or(|bottom| row < bottom)
    }

    /// Backscatter at a pixel centre (before speckle): lumen inside any disc, else wall inside any
    /// wall ring, else gel.
    fn echo(&self, column: u32, row: u32) -> f64 {
        let (x, y) = (f64::from(column), f64::from(row));
        let mut echo = self.tissue_echo;
        for disc in &self.discs {
            let d = (x - disc.centre_px[0]).hypot(y - disc.centre_px[1]);
            if d < disc.radius_px {
                return self.lumen_echo;
            }
            if d < disc.radius_px + disc.wall_px {
                echo = self.wall_echo;
            }
        }
        echo
    }

    /// The frame and its truth mask (255 = lumen), speckle drawn from `seed`.
    pub fn render(&self, seed: u64) -> (GrayImage, GrayImage) {
        let (columns, rows) = (self.columns.max(1), self.rows.max(1));
        let (w, h) = (columns as usize, rows as usize);
        let speckle = speckle_field(w, h, seed);
        let floor_db = self.white_level_db - self.dynamic_range_db;
        let scale = 255.0 / self.dynamic_range_db;
        let mut frame = vec![0u8; w * h];
        let mut truth = vec![0u8; w * h];
        for row in 0..rows {
            for column in 0..columns {
                if !self.has_signal(column, row) {
                    continue;
                }
                let i = row as usize * w + column as usize;
                let echo = self.echo(column, row);
                if self.discs.iter().any(|d| inside(d, column, row)) {
                    truth[i] = 255;
                }
                let amplitude = echo * speckle[i];
                let level_db =
                    20.0 * amplitude.max(1e-6).log10() - self.attenuation_db_per_row * f64::from(row);
                frame[i] = ((level_db - floor_db) * scale).round().clamp(0.0, 255.0) as u8;
            }
        }
        (
            GrayImage::new(columns, rows, frame).expect("columns * rows pixels"),
            GrayImage::new(columns, rows, truth).expect("columns * rows pixels"),
        )
    }
}

fn inside(disc: &LumenDisc, column: u32, row: u32) -> bool {
    (f64::from(column) - disc.centre_px[0]).hypot(f64::from(row) - disc.centre_px[1]) < disc.radius_px
}

/// A Rayleigh envelope with unit mean square and a grain of about two pixels: the magnitude of a
/// complex white Gaussian field averaged over 2 x 2 pixels (which keeps the field Gaussian, so the
/// envelope stays Rayleigh).
fn speckle_field(w: usize, h: usize, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (fw, fh) = (w + 1, h + 1);
    let mut gaussian = || {
        // Box-Muller: two uniform draws to one standard normal (the second of the pair is not needed).
        let u: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
        let v: f64 = rng.random();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    };
    let field: Vec<(f64, f64)> = (0..fw * fh).map(|_| (gaussian(), gaussian())).collect();
    let mut envelope = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let (mut i, mut q) = (0.0, 0.0);
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let (gi, gq) = field[(y + dy) * fw + x + dx];
                i += gi;
                q += gq;
            }
            // The mean of four unit normals has variance 1/4; halving the sum restores unit variance.
            let (i, q) = (0.5 * i, 0.5 * q);
            envelope.push(((i * i + q * q) * 0.5).sqrt());
        }
    }
    envelope
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speckle_has_unit_mean_square_and_the_lumen_is_dark() {
        let scene = BmodeScene::twin_like();
        let field = speckle_field(150, 200, 3);
        let mean_square = field.iter().map(|a| a * a).sum::<f64>() / field.len() as f64;
        assert!((mean_square - 1.0).abs() < 0.03, "mean square {mean_square}");
        let (frame, truth) = scene.render(3);
        let mean = |lumen: bool| {
            let values: Vec<f64> = frame
                .pixels()
                .iter()
                .zip(truth.pixels())
                .filter(|(_, t)| (**t == 255) == lumen)
                .map(|(p, _)| f64::from(*p))
                .collect();
            values.iter().sum::<f64>() / values.len() as f64
        };
        let (lumen, tissue) = (mean(true), mean(false));
        assert!(
            lumen < 5.0 && tissue > 90.0,
            "lumen {lumen:.1}, tissue {tissue:.1}"
        );
        let truth_area = truth
            .pixels()
            .iter()
            .map(|p| usize::from(*p == 255))
            .sum::<usize>() as f64;
        let disc_area = std::f64::consts::PI * 12.0 * 12.0;
        assert!(
            (truth_area - disc_area).abs() < 0.03 * disc_area,
            "truth area {truth_area}"
        );
    }
}
