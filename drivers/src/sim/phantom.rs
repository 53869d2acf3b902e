//! The simulated phantom in its own (object) frame: the gel block, the anechoic vessels, the
//! object-fixed speckle field, the drawn line and the marker spheres.
//!
//! Everything here is a pure function of object coordinates, so the phantom moves as one rigid
//! body: the speckle a probe sees at a given object-relative pose is the same before and after the
//! object moved. Object frame: see [`super::scenario`] (x along the block, z up, origin at the top
//! centre).

use nalgebra::{Point2, Point3, Rotation3, Vector3};

use marus_pipeline::line::polyline;
use marus_pipeline::synthetic::{DrawnLine, MARKER_DIAMETER_MM, Phantom, SphereMarker};

use super::scenario::Scenario;

/// An anechoic tube.
#[derive(Debug, Clone, PartialEq)]
pub struct Vessel {
    /// Centre line, object frame, mm.
    pub centerline_mm: Vec<Point3<f64>>,
    /// Lumen radius, mm.
    pub radius_mm: f64,
}

impl Vessel {
    /// Distance from `p` to the centre line, mm.
    pub fn distance_mm(&self, p: &Point3<f64>) -> f64 {
        polyline::distance_to(p, &self.centerline_mm)
    }
}

/// Acoustic properties of the phantom (relative backscatter amplitudes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Acoustics {
    /// Backscatter of the gel.
    pub tissue_echo: f64,
    /// Backscatter inside a vessel (anechoic: blood scatters little).
    pub lumen_echo: f64,
    /// Backscatter of the vessel wall.
    pub wall_echo: f64,
    /// Wall thickness, mm.
    pub wall_thickness_mm: f64,
    /// Lattice spacing of the speckle field, mm (the speckle grain).
    pub speckle_cell_mm: f64,
}

impl Default for Acoustics {
    fn default() -> Self {
        Self {
            tissue_echo: 1.0,
            lumen_echo: 0.02,
            wall_echo: 2.5,
            wall_thickness_mm: 0.6,
            speckle_cell_mm: 0.4,
        }
    }
}

/// The period of the drawn line's width variation, mm of xy arc length (the scenario gives only the
/// extremes; one narrow-wide-narrow cycle every 80 mm looks like a hand-drawn marker stroke).
pub const LINE_WIDTH_PERIOD_MM: f64 = 80.0;
/// The ink colour of the drawn line.
pub const LINE_INK_RGB: [u8; 3] = [200, 30, 40];

/// The phantom of a scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct SimPhantom {
    /// The block.
    pub shape: Phantom,
    /// Vessels.
    pub vessels: Vec<Vessel>,
    /// The drawn line.
    pub line: DrawnLine,
    /// The marker spheres (scenario order; the first two are the line's end markers).
    pub markers: Vec<SphereMarker>,
    /// Seed of the speckle field.
    pub speckle_seed: u64,
    /// Acoustic properties.
    pub acoustics: Acoustics,
}

impl SimPhantom {
    /// The phantom of a validated scenario.
    pub fn from_scenario(scenario: &Scenario) -> Self {
        let shape = scenario.phantom_shape();
        let vessels = scenario
            .phantom
            .vessels
            .iter()
            .map(|v| Vessel {
                centerline_mm: v.centerline_mm.iter().map(|p| Point3::from(*p)).collect(),
                radius_mm: v.radius_mm,
            })
            .collect();
        let line = DrawnLine {
            points_xy_mm: scenario.line_points_xy(),
            width_min_mm: scenario.line.width_mm[0],
            width_max_mm: scenario.line.width_mm[1],
            width_period_mm: LINE_WIDTH_PERIOD_MM,
            width_phase_rad: 0.0,
            ink_rgb: LINE_INK_RGB,
        };
        let markers = scenario
            .marker_points_xy()
            .into_iter()
            .map(|xy| SphereMarker::on_surface(&shape, xy, 0.5 * MARKER_DIAMETER_MM))
            .collect();
        Self {
            shape,
            vessels,
            line,
            markers,
            speckle_seed: scenario.phantom.speckle_seed,
            acoustics: Acoustics::default(),
        }
    }

    /// How far `p` (object frame) is below the top surface, along the surface normal, mm (negative
    /// above it). Only meaningful over the top's footprint.
    pub fn depth_below_top_mm(&self, p: &Point3<f64>) -> f64 {
        match self.shape.top_radius_mm {
            Some(r) => r - (p.y * p.y + (p.z + r) * (p.z + r)).sqrt(),
            None => -p.z,
        }
    }

    /// The outward normal of the top surface nearest to `p` (object frame).
    pub fn top_normal_at(&self, p: &Point3<f64>) -> Vector3<f64> {
        match self.shape.top_radius_mm {
            Some(r) => Vector3::new(0.0, p.y, p.z + r)
                .try_normalize(1e-12)
                .unwrap_or_else(Vector3::z),
            None => Vector3::z(),
        }
    }

    /// Whether `p`'s xy lies over the top's footprint.
    pub fn over_footprint(&self, p: &Point3<f64>) -> bool {
        self.shape.top_contains(p.xy())
    }

    /// Whether `p` is inside the gel.
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        self.over_footprint(p) && p.z >= -self.shape.size_mm[2] && self.depth_below_top_mm(p) >= 0.0
    }

    /// Backscatter amplitude (before speckle) at `p`: 0 outside the gel, low in a lumen, high in a wall.
    pub fn echogenicity(&self, p: &Point3<f64>) -> f64 {
        if !self.contains(p) {
            return 0.0;
        }
        let a = &self.acoustics;
        let mut echo = a.tissue_echo;
        for vessel in &self.vessels {
            let d = vessel.distance_mm(p);
            if d < vessel.radius_mm {
                return a.lumen_echo;
            }
            if d < vessel.radius_mm + a.wall_thickness_mm {
                echo = a.wall_echo;
            }
        }
        echo
    }

    /// The speckle envelope at `p`: Rayleigh-distributed with unit mean square, a deterministic function
    /// of object coordinates (it moves with the object).
    pub fn speckle(&self, p: &Point3<f64>) -> f64 {
        speckle_envelope(p, self.acoustics.speckle_cell_mm, self.speckle_seed)
    }

    /// The true centre line of the stroke on the top surface, object frame, every `spacing_mm` of xy
    /// arc length.
    pub fn line_on_surface(&self, spacing_mm: f64) -> Vec<Point3<f64>> {
        polyline::resample(&self.line.points_xy_mm, spacing_mm)
            .into_iter()
            .map(|xy| self.shape.top_point(xy))
            .collect()
    }

    /// The point of the top surface above `xy`.
    pub fn top_point(&self, xy: Point2<f64>) -> Point3<f64> {
        self.shape.top_point(xy)
    }
}

/// A hash of a lattice point and a seed to a 64-bit value (splitmix-style mixing).
fn lattice_hash(ix: i64, iy: i64, iz: i64, seed: u64) -> u64 {
    let mut h = seed ^ 0x9E37_79B9_7F4A_7C15;
    for v in [ix, iy, iz] {
        h ^= (v as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h = (h ^ (h >> 31)).wrapping_mul(0x94D0_49BB_1331_11EB);
        h ^= h >> 29;
    }
    h
}

/// Two independent, nearly standard normal values at a lattice point: each is the sum of four bytes of
/// the hash (Irwin-Hall, variance 4 (256² - 1) / 12), centred and scaled. Far cheaper than Box-Muller
/// (no logarithm or sine per corner) and indistinguishable in the speckle's envelope statistics.
fn lattice_gaussians(ix: i64, iy: i64, iz: i64, seed: u64) -> (f64, f64) {
    const MEAN: f64 = 4.0 * 127.5;
    const INV_SD: f64 = 1.0 / 147.800_541_27;
    let h = lattice_hash(ix, iy, iz, seed);
    let byte_sum = |v: u64| ((v & 0xFF) + ((v >> 8) & 0xFF) + ((v >> 16) & 0xFF) + ((v >> 24) & 0xFF)) as f64;
    ((byte_sum(h) - MEAN) * INV_SD, (byte_sum(h >> 32) - MEAN) * INV_SD)
}

fn smoothstep(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

/// Two unit-variance Gaussian fields (in-phase and quadrature) interpolated from one lattice: the
/// interpolation weights are normalised by their norm, so the variance is 1 everywhere in a cell and
/// the lattice does not show as a brightness pattern.
fn gaussian_pair(q: &Vector3<f64>, seed: u64) -> (f64, f64) {
    let (fx, fy, fz) = (q.x.floor(), q.y.floor(), q.z.floor());
    let (ix, iy, iz) = (fx as i64, fy as i64, fz as i64);
    let (tx, ty, tz) = (smoothstep(q.x - fx), smoothstep(q.y - fy), smoothstep(q.z - fz));
    let (mut i_sum, mut q_sum, mut w_squared) = (0.0, 0.0, 0.0);
    for (dz, wz) in [(0, 1.0 - tz), (1, tz)] {
        for (dy, wy) in [(0, 1.0 - ty), (1, ty)] {
            for (dx, wx) in [(0, 1.0 - tx), (1, tx)] {
                let w = wx * wy * wz;
                let (gi, gq) = lattice_gaussians(ix + dx, iy + dy, iz + dz, seed);
                i_sum += w * gi;
                q_sum += w * gq;
                w_squared += w * w;
            }
        }
    }
    let norm = w_squared.sqrt().max(1e-12);
    (i_sum / norm, q_sum / norm)
}

/// Rayleigh speckle envelope with unit mean square at `p` (mm): the magnitude of a complex Gaussian
/// field made of two lattices, the second turned and shifted so that neither lattice's axes show.
pub fn speckle_envelope(p: &Point3<f64>, cell_mm: f64, seed: u64) -> f64 {
    // A fixed, irrational-looking turn of the second lattice.
    let turn = Rotation3::from_euler_angles(0.61, 1.13, 0.37);
    let q1 = p.coords / cell_mm;
    let q2 = turn * q1 + Vector3::new(0.31, 0.77, 0.53);
    let (i1, q1v) = gaussian_pair(&q1, seed);
    let (i2, q2v) = gaussian_pair(&q2, seed.wrapping_add(0x5851_F42D_4C95_7F2D));
    let in_phase = (i1 + i2) * std::f64::consts::FRAC_1_SQRT_2;
    let quadrature = (q1v + q2v) * std::f64::consts::FRAC_1_SQRT_2;
    ((in_phase * in_phase + quadrature * quadrature) * 0.5).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speckle_has_unit_mean_square_and_rayleigh_spread() {
        let n = 20_000;
        let values: Vec<f64> = (0..n)
            .map(|i| {
                let i = f64::from(i);
                speckle_envelope(
                    &Point3::new(i * 0.913, (i * 0.37).sin() * 40.0, i * 0.011),
                    0.4,
                    9,
                )
            })
            .collect();
        let mean_square = values.iter().map(|v| v * v).sum::<f64>() / f64::from(n);
        let mean = values.iter().sum::<f64>() / f64::from(n);
        // Rayleigh with E[A^2] = 1: mean = sqrt(pi)/2 = 0.886.
        assert!((mean_square - 1.0).abs() < 0.05, "mean square {mean_square}");
        assert!((mean - 0.886).abs() < 0.03, "mean {mean}");
    }

    #[test]
    fn vessel_lumen_is_dark_and_gel_is_not() {
        let phantom = SimPhantom::from_scenario(&Scenario::default());
        // The default vessel passes (0, 5, -30).
        assert!(phantom.echogenicity(&Point3::new(0.0, 5.0, -30.0)) < 0.05);
        assert!((phantom.echogenicity(&Point3::new(0.0, 30.0, -30.0)) - 1.0).abs() < 1e-12);
        assert!(phantom.echogenicity(&Point3::new(0.0, 5.0, 5.0)) == 0.0);
        assert!(phantom.echogenicity(&Point3::new(0.0, 5.0, -71.0)) == 0.0);
        let wall = phantom.echogenicity(&Point3::new(0.0, 5.0, -30.0 + 3.3));
        assert!(wall > 2.0, "wall echo {wall}");
    }
}
