//! Comparing two volumes the way people compare a reconstruction against ImFusion, PLUS or their own
//! code: both are resampled onto one grid, and the agreement is measured where both have data.
//!
//! ```text
//!  grid voxel (i, j, k) --grid.reference_from_volume--> p (reference mm)
//!     p --first.volume_from_reference-->  continuous index in `first`  --nearest | trilinear--> a
//!     p --second.volume_from_reference--> continuous index in `second` --nearest | trilinear--> b
//!  covered(x) = x is inside its volume's box and every voxel it is read from is > background
//!  overlap = covered(a) and covered(b):  MAE, RMSE, bias, max |a - b|, NCC, fraction |a - b| <= tol
//! ```
//!
//! "Covered" is the overlap-aware part: a compounded volume is 0 where no frame reached (PLUS writes
//! the same), so the error metrics are taken over the voxels both volumes cover, and the coverage of
//! each (and their Dice/Jaccard agreement) is reported beside them. PLUS's own regression check, the
//! fraction of *all* voxels within a tolerance, is reported too (`within_tolerance_all`, over the
//! grid voxels that lie inside both boxes, covered or not).
//!
//! Trilinear resampling reads a voxel as covered only when all corners with a non-zero weight are
//! covered, so the border of the data is never blended with the empty background. When a volume's
//! lattice is the grid itself (same dims, origin, spacing, direction) it is read directly, without
//! interpolation, so identical volumes compare exactly.
//!
//! Sums are accumulated per z-plane in f64 (exact for u8 volumes up to 2^53 / 255^2 voxels) and added
//! in plane order, so a comparison is deterministic whatever the thread count.

use nalgebra::{Matrix4, Vector3, Vector4};
use rayon::prelude::*;

use crate::geometry::VolumeGeometry;
use crate::io::ScalarVolume;
use crate::volume::Volume;

/// The voxel values of a volume, borrowed (x fastest, then y, then z).
#[derive(Debug, Clone, Copy)]
pub enum VoxelValues<'a> {
    /// Grey values (compounded volumes, PLUS output).
    U8(&'a [u8]),
    /// Single-precision values (ImFusion exports, network outputs).
    F32(&'a [f32]),
    /// Double-precision values ([`ScalarVolume`]).
    F64(&'a [f64]),
}

impl VoxelValues<'_> {
    /// Number of voxels.
    pub fn len(&self) -> usize {
        match self {
            Self::U8(v) => v.len(),
            Self::F32(v) => v.len(),
            Self::F64(v) => v.len(),
        }
    }

    /// Whether there are no voxels.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    #[inline]
    fn get(&self, index: usize) -> f64 {
        match self {
            Self::U8(v) => f64::from(v[index]),
            Self::F32(v) => f64::from(v[index]),
            Self::F64(v) => v[index],
        }
    }
}

/// A volume to compare: its lattice and its values, borrowed (no copy).
#[derive(Debug, Clone, Copy)]
pub struct VolumeView<'a> {
    /// Where the voxels are.
    pub geometry: &'a VolumeGeometry,
    /// The values, `geometry.voxel_count()` of them.
    pub values: VoxelValues<'a>,
}

impl<'a> From<&'a Volume> for VolumeView<'a> {
    fn from(volume: &'a Volume) -> Self {
        Self {
            geometry: &volume.geometry,
            values: VoxelValues::U8(&volume.voxels),
        }
    }
}

impl<'a> From<&'a ScalarVolume> for VolumeView<'a> {
    fn from(volume: &'a ScalarVolume) -> Self {
        Self {
            geometry: &volume.geometry,
            values: VoxelValues::F64(&volume.voxels),
        }
    }
}

/// The grid both volumes are resampled onto.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum CompareGrid {
    /// The first volume's lattice (the first volume is then read without interpolation).
    #[default]
    First,
    /// The second volume's lattice.
    Second,
    /// Any lattice.
    Explicit(VolumeGeometry),
}

/// How a volume is read between voxel centres.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Resampling {
    /// The nearest voxel.
    Nearest,
    /// Trilinear between the 8 surrounding voxels.
    #[default]
    Linear,
}

impl Resampling {
    /// Parses `nearest` or `linear`.
    pub fn parse(name: &str) -> Option<Self> {
        match name.to_ascii_lowercase().as_str() {
            "nearest" => Some(Self::Nearest),
            "linear" | "trilinear" => Some(Self::Linear),
            _ => None,
        }
    }
}

/// Settings of [`compare`].
#[derive(Debug, Clone, PartialEq)]
pub struct CompareOptions {
    /// The common grid.
    pub grid: CompareGrid,
    /// How volumes not on the grid are read.
    pub resampling: Resampling,
    /// `|a - b| <= tolerance` counts as agreeing (grey levels; IGSIO's regression tests use 2).
    pub tolerance: f64,
    /// Values `<= background` are "no data" (0 for compounded volumes).
    pub background: f64,
}

impl Default for CompareOptions {
    fn default() -> Self {
        Self {
            grid: CompareGrid::First,
            resampling: Resampling::Linear,
            tolerance: 2.0,
            background: 0.0,
        }
    }
}

/// Why two volumes cannot be compared.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CompareError {
    /// A volume's value count does not match its geometry.
    #[error("the {which} volume holds {found} values but its geometry has {expected} voxels")]
    SizeMismatch {
        /// `first` or `second`.
        which: &'static str,
        /// `geometry.voxel_count()`.
        expected: u64,
        /// Values given.
        found: usize,
    },
    /// The tolerance or background is not a finite number (or the tolerance is negative).
    #[error("compare option {name} must be a finite number{}, got {value}", if *.name == "tolerance" { " >= 0" } else { "" })]
    BadOption {
        /// `tolerance` or `background`.
        name: &'static str,
        /// The value given.
        value: f64,
    },
}

/// Agreement where both volumes have data.
#[derive(Debug, Clone, PartialEq)]
pub struct OverlapMetrics {
    /// Mean of `|a - b|`.
    pub mae: f64,
    /// Root mean square of `a - b`.
    pub rmse: f64,
    /// Mean of `a - b` (positive: the first volume is brighter).
    pub bias: f64,
    /// Largest `|a - b|`.
    pub max_abs_difference: f64,
    /// Pearson correlation of `a` and `b` (normalised cross-correlation); `None` when either is
    /// constant over the overlap.
    pub ncc: Option<f64>,
    /// Fraction of the overlap with `|a - b| <= tolerance`.
    pub within_tolerance: f64,
    /// Mean of `a` over the overlap.
    pub mean_first: f64,
    /// Mean of `b` over the overlap.
    pub mean_second: f64,
}

/// The result of [`compare`].
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// The grid the volumes were compared on.
    pub grid: VolumeGeometry,
    /// Voxels of the grid.
    pub voxels: u64,
    /// Grid voxels the first volume covers.
    pub covered_first: u64,
    /// Grid voxels the second volume covers.
    pub covered_second: u64,
    /// Grid voxels both cover.
    pub overlap: u64,
    /// Grid voxels either covers.
    pub union: u64,
    /// `covered_first / voxels`.
    pub coverage_first: f64,
    /// `covered_second / voxels`.
    pub coverage_second: f64,
    /// `2 overlap / (covered_first + covered_second)` (0 when neither covers anything).
    pub dice: f64,
    /// `overlap / union` (0 when neither covers anything).
    pub jaccard: f64,
    /// The metrics over the overlap; `None` when the volumes do not overlap.
    pub metrics: Option<OverlapMetrics>,
    /// Grid voxels inside both volumes' boxes (covered or not).
    pub inside_both: u64,
    /// Fraction of `inside_both` with `|a - b| <= tolerance`, background included (PLUS's check).
    pub within_tolerance_all: f64,
    /// The tolerance used, grey levels.
    pub tolerance: f64,
}

/// A sample of one volume at a grid voxel.
#[derive(Debug, Clone, Copy)]
struct Sample {
    inside: bool,
    covered: bool,
    value: f64,
}

const OUTSIDE: Sample = Sample {
    inside: false,
    covered: false,
    value: 0.0,
};

/// How close (in voxels) a continuous index must be to a voxel centre to read that voxel alone, and
/// two lattices' origins to count as the same lattice. File formats print about 6 significant digits
/// (PLUS writes `Offset = -74.5217 165.573 29.072`, 8e-4 voxel from the origin it computed), so a
/// tighter tolerance would interpolate volumes that sit on the same grid.
const INDEX_EPSILON: f64 = 1e-3;

/// Reads one volume at the grid's voxel centres.
struct Sampler<'a> {
    view: VolumeView<'a>,
    /// `None` when the volume's lattice is the grid (direct indexing).
    index_from_grid: Option<Matrix4<f64>>,
    resampling: Resampling,
    background: f64,
}

/// Same dims, spacing and direction (to 1e-9 relative), origins within [`INDEX_EPSILON`] voxels.
fn same_lattice(a: &VolumeGeometry, b: &VolumeGeometry) -> bool {
    a.dims == b.dims
        && (0..3).all(|i| {
            let spacing = a.spacing_mm[i];
            (a.spacing_mm[i] - b.spacing_mm[i]).abs() <= 1e-9 * spacing
                && (a.origin_mm - b.origin_mm).norm() <= INDEX_EPSILON * spacing
        })
        && (a.direction - b.direction).abs().max() <= 1e-9
}

impl<'a> Sampler<'a> {
    fn new(view: VolumeView<'a>, grid: &VolumeGeometry, resampling: Resampling, background: f64) -> Self {
        let index_from_grid = (!same_lattice(view.geometry, grid))
            .then(|| view.geometry.volume_from_reference() * grid.reference_from_volume());
        Self {
            view,
            index_from_grid,
            resampling,
            background,
        }
    }

    #[inline]
    fn voxel(&self, i: usize, j: usize, k: usize) -> f64 {
        let [nx, ny, _] = self.view.geometry.dims;
        self.view.values.get((k * ny as usize + j) * nx as usize + i)
    }

    #[inline]
    fn sample(&self, i: u32, j: u32, k: u32) -> Sample {
        let Some(m) = &self.index_from_grid else {
            let value = self.voxel(i as usize, j as usize, k as usize);
            return Sample {
                inside: true,
                covered: value > self.background,
                value,
            };
        };
        let q = m * Vector4::new(f64::from(i), f64::from(j), f64::from(k), 1.0);
        let q = Vector3::new(q.x, q.y, q.z);
        let dims = self.view.geometry.dims.map(f64::from);
        match self.resampling {
            Resampling::Nearest => {
                if (0..3).any(|a| q[a] < -0.5 - INDEX_EPSILON || q[a] > dims[a] - 0.5 + INDEX_EPSILON) {
                    return OUTSIDE;
                }
                let index = |a: usize| (q[a].round().clamp(0.0, dims[a] - 1.0)) as usize;
                let value = self.voxel(index(0), index(1), index(2));
                Sample {
                    inside: true,
                    covered: value > self.background,
                    value,
                }
            }
            Resampling::Linear => {
                if (0..3).any(|a| q[a] < -INDEX_EPSILON || q[a] > dims[a] - 1.0 + INDEX_EPSILON) {
                    return OUTSIDE;
                }
                // Lower corner and weight of the upper one, per axis; a coordinate within
                // INDEX_EPSILON of a voxel centre reads that voxel alone.
                let mut lower = [0usize; 3];
                let mut upper_weight = [0.0f64; 3];
                for a in 0..3 {
                    let c = q[a].clamp(0.0, dims[a] - 1.0);
                    let nearest = c.round();
                    if (c - nearest).abs() <= INDEX_EPSILON {
                        lower[a] = nearest as usize;
                        upper_weight[a] = 0.0;
                    } else {
                        lower[a] = c.floor() as usize;
                        upper_weight[a] = c - c.floor();
                    }
                }
                let mut value = 0.0;
                let mut covered = true;
                for corner in 0..8 {
                    let mut weight = 1.0;
                    let mut index = [0usize; 3];
                    for a in 0..3 {
                        let up = corner >> a & 1 == 1;
                        let w = if up {
                            upper_weight[a]
                        } else {
                            1.0 - upper_weight[a]
                        };
                        weight *= w;
                        index[a] = lower[a] + usize::from(up);
                    }
                    if weight == 0.0 {
                        continue;
                    }
                    let v = self.voxel(index[0], index[1], index[2]);
                    covered &= v > self.background;
                    value += weight * v;
                }
                Sample {
                    inside: true,
                    covered,
                    value,
                }
            }
        }
    }
}

/// Sums over one z-plane of the grid.
#[derive(Debug, Clone, Copy, Default)]
struct PlaneSums {
    covered_first: u64,
    covered_second: u64,
    overlap: u64,
    inside_both: u64,
    within_all: u64,
    within: u64,
    sum_a: f64,
    sum_b: f64,
    sum_aa: f64,
    sum_bb: f64,
    sum_ab: f64,
    sum_abs: f64,
    max_abs: f64,
}

impl PlaneSums {
    fn add(mut self, o: &Self) -> Self {
        self.covered_first += o.covered_first;
        self.covered_second += o.covered_second;
        self.overlap += o.overlap;
        self.inside_both += o.inside_both;
        self.within_all += o.within_all;
        self.within += o.within;
        self.sum_a += o.sum_a;
        self.sum_b += o.sum_b;
        self.sum_aa += o.sum_aa;
        self.sum_bb += o.sum_bb;
        self.sum_ab += o.sum_ab;
        self.sum_abs += o.sum_abs;
        self.max_abs = self.max_abs.max(o.max_abs);
        self
    }
}

fn check_size(which: &'static str, view: &VolumeView<'_>) -> Result<(), CompareError> {
    let expected = view.geometry.voxel_count();
    if view.values.len() as u64 != expected {
        return Err(CompareError::SizeMismatch {
            which,
            expected,
            found: view.values.len(),
        });
    }
    Ok(())
}

fn ratio(n: u64, d: u64) -> f64 {
    if d == 0 { 0.0 } else { n as f64 / d as f64 }
}

/// Resamples `first` and `second` onto one grid and measures how well they agree (see the module
/// documentation).
pub fn compare(
    first: VolumeView<'_>,
    second: VolumeView<'_>,
    options: &CompareOptions,
) -> Result<Comparison, CompareError> {
    check_size("first", &first)?;
    check_size("second", &second)?;
    if !(options.tolerance.is_finite() && options.tolerance >= 0.0) {
        return Err(CompareError::BadOption {
            name: "tolerance",
            value: options.tolerance,
        });
    }
    if !options.background.is_finite() {
        return Err(CompareError::BadOption {
            name: "background",
            value: options.background,
        });
    }
    let grid = match &options.grid {
        CompareGrid::First => first.geometry.clone(),
        CompareGrid::Second => second.geometry.clone(),
        CompareGrid::Explicit(g) => g.clone(),
    };
    let sample_first = Sampler::new(first, &grid, options.resampling, options.background);
    let sample_second = Sampler::new(second, &grid, options.resampling, options.background);
    let [nx, ny, nz] = grid.dims;
    let tolerance = options.tolerance;
    let planes: Vec<PlaneSums> = (0..nz)
        .into_par_iter()
        .map(|k| {
            let mut s = PlaneSums::default();
            for j in 0..ny {
                for i in 0..nx {
                    let a = sample_first.sample(i, j, k);
                    let b = sample_second.sample(i, j, k);
                    s.covered_first += u64::from(a.covered);
                    s.covered_second += u64::from(b.covered);
                    if a.inside && b.inside {
                        s.inside_both += 1;
                        s.within_all += u64::from((a.value - b.value).abs() <= tolerance);
                    }
                    if a.covered && b.covered {
                        let d = a.value - b.value;
                        s.overlap += 1;
                        s.within += u64::from(d.abs() <= tolerance);
                        s.sum_a += a.value;
                        s.sum_b += b.value;
                        s.sum_aa += a.value * a.value;
                        s.sum_bb += b.value * b.value;
                        s.sum_ab += a.value * b.value;
                        s.sum_abs += d.abs();
                        s.max_abs = s.max_abs.max(d.abs());
                    }
                }
            }
            s
        })
        .collect();
    let total = planes.iter().fold(PlaneSums::default(), PlaneSums::add);
    let voxels = grid.voxel_count();
    let union = total.covered_first + total.covered_second - total.overlap;
    let metrics = (total.overlap > 0).then(|| {
        let n = total.overlap as f64;
        let mean_a = total.sum_a / n;
        let mean_b = total.sum_b / n;
        // sum (a - b)^2 = saa - 2 sab + sbb; clamp the rounding of the float case at 0.
        let sum_sq = (total.sum_aa - 2.0 * total.sum_ab + total.sum_bb).max(0.0);
        let var_a = (total.sum_aa / n - mean_a * mean_a).max(0.0);
        let var_b = (total.sum_bb / n - mean_b * mean_b).max(0.0);
        let cov = total.sum_ab / n - mean_a * mean_b;
        let ncc = (var_a > 0.0 && var_b > 0.0).then(|| (cov / (var_a * var_b).sqrt()).clamp(-1.0, 1.0));
        OverlapMetrics {
            mae: total.sum_abs / n,
            rmse: (sum_sq / n).sqrt(),
            bias: mean_a - mean_b,
            max_abs_difference: total.max_abs,
            ncc,
            within_tolerance: total.within as f64 / n,
            mean_first: mean_a,
            mean_second: mean_b,
        }
    });
    Ok(Comparison {
        voxels,
        covered_first: total.covered_first,
        covered_second: total.covered_second,
        overlap: total.overlap,
        union,
        coverage_first: ratio(total.covered_first, voxels),
        coverage_second: ratio(total.covered_second, voxels),
        dice: ratio(2 * total.overlap, total.covered_first + total.covered_second),
        jaccard: ratio(total.overlap, union),
        metrics,
        inside_both: total.inside_both,
        within_tolerance_all: ratio(total.within_all, total.inside_both),
        tolerance,
        grid,
    })
}

impl Comparison {
    /// A plain-text table of the metrics, one `name value` row each (what the example scripts print).
    pub fn table(&self, first_name: &str, second_name: &str) -> String {
        let g = &self.grid;
        let mut rows: Vec<(String, String)> = vec![
            (
                "grid".into(),
                format!(
                    "{}x{}x{} voxels of {:.3}x{:.3}x{:.3} mm",
                    g.dims[0], g.dims[1], g.dims[2], g.spacing_mm[0], g.spacing_mm[1], g.spacing_mm[2]
                ),
            ),
            (
                format!("coverage {first_name}"),
                format!("{:.4} ({} voxels)", self.coverage_first, self.covered_first),
            ),
            (
                format!("coverage {second_name}"),
                format!("{:.4} ({} voxels)", self.coverage_second, self.covered_second),
            ),
            ("overlap".into(), format!("{} voxels", self.overlap)),
            ("dice".into(), format!("{:.4}", self.dice)),
            ("jaccard".into(), format!("{:.4}", self.jaccard)),
        ];
        match &self.metrics {
            None => rows.push(("error metrics".into(), "none (no overlap)".into())),
            Some(m) => {
                rows.push(("mae".into(), format!("{:.4}", m.mae)));
                rows.push(("rmse".into(), format!("{:.4}", m.rmse)));
                rows.push((
                    format!("bias ({first_name} - {second_name})"),
                    format!("{:.4}", m.bias),
                ));
                rows.push(("max |difference|".into(), format!("{:.4}", m.max_abs_difference)));
                rows.push((
                    "ncc".into(),
                    m.ncc.map_or_else(
                        || "undefined (a constant volume)".into(),
                        |ncc| format!("{ncc:.6}"),
                    ),
                ));
                rows.push((
                    format!("within +-{} (overlap)", self.tolerance),
                    format!("{:.4}", m.within_tolerance),
                ));
            }
        }
        rows.push((
            format!("within +-{} (all)", self.tolerance),
            format!("{:.4} of {} voxels", self.within_tolerance_all, self.inside_both),
        ));
        let width = rows.iter().map(|(label, _)| label.len()).max().unwrap_or(0) + 2;
        rows.iter().fold(String::new(), |mut out, (label, value)| {
            use std::fmt::Write as _;
            // Writing into a String cannot fail.
            let _ = writeln!(out, "{label:<width$}{value}");
            out
        })
    }
}

#[cfg(test)]
// Exactness is the point of these tests: the values are ratios of small integer counts or differences of
// integers, which f64 represents exactly.
#[allow(clippy::float_cmp)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Rotation3;

    fn geometry(origin: [f64; 3], spacing: f64, dims: [u32; 3]) -> VolumeGeometry {
        VolumeGeometry::new(origin.into(), Vector3::repeat(spacing), dims).unwrap()
    }

    /// A ramp along x: value 10 + 3 i (nothing is background).
    fn ramp(origin: [f64; 3]) -> Volume {
        let g = geometry(origin, 1.0, [20, 10, 5]);
        let voxels = (0..g.voxel_count() as usize)
            .map(|n| (10 + 3 * (n % 20)) as u8)
            .collect();
        Volume { geometry: g, voxels }
    }

    /// A pattern with structure in all three axes, background 0 on a border.
    fn pattern(g: VolumeGeometry) -> Volume {
        let [nx, ny, nz] = g.dims;
        let mut voxels = vec![0u8; g.voxel_count() as usize];
        for k in 1..nz - 1 {
            for j in 1..ny - 1 {
                for i in 1..nx - 1 {
                    voxels[g.index(i, j, k)] = (1 + (i * 7 + j * 13 + k * 29) % 250) as u8;
                }
            }
        }
        Volume { geometry: g, voxels }
    }

    #[test]
    fn identical_volumes_agree_exactly() {
        let a = pattern(geometry([-4.0, 2.0, 7.5], 0.5, [12, 9, 7]));
        let c = compare((&a).into(), (&a).into(), &CompareOptions::default()).unwrap();
        let m = c.metrics.as_ref().unwrap();
        assert_eq!(c.voxels, 12 * 9 * 7);
        assert_eq!(c.overlap, 10 * 7 * 5);
        assert_eq!(c.covered_first, c.overlap);
        assert_eq!(c.covered_second, c.overlap);
        assert_eq!(
            (m.mae, m.rmse, m.bias, m.max_abs_difference),
            (0.0, 0.0, 0.0, 0.0)
        );
        assert_relative_eq!(m.ncc.unwrap(), 1.0, epsilon = 1e-12);
        assert_eq!((m.within_tolerance, c.within_tolerance_all), (1.0, 1.0));
        assert_eq!((c.dice, c.jaccard), (1.0, 1.0));
        assert_relative_eq!(c.coverage_first, 350.0 / 756.0, epsilon = 1e-15);
    }

    #[test]
    fn origins_printed_to_six_digits_are_the_same_lattice() {
        // PLUS writes the origin with 6 significant digits: 8e-4 voxel off is still the same grid.
        let a = pattern(geometry(
            [-74.521_700_39, 165.573_423_85, 29.071_965_41],
            0.5,
            [12, 9, 7],
        ));
        let b = Volume {
            geometry: geometry([-74.5217, 165.573, 29.072], 0.5, [12, 9, 7]),
            voxels: a.voxels.clone(),
        };
        let c = compare((&a).into(), (&b).into(), &CompareOptions::default()).unwrap();
        assert_eq!(c.metrics.unwrap().max_abs_difference, 0.0);
        assert_eq!(c.within_tolerance_all, 1.0);
    }

    #[test]
    fn a_copy_shifted_by_one_voxel_differs_by_the_ramp_step() {
        // b holds the same voxels one voxel further along +x: b(p) = a(p - 1 voxel), so on a's grid
        // a - b = 3 wherever both exist (i = 1..19), and the NCC of two ramps is 1.
        let a = ramp([0.0, 0.0, 0.0]);
        let b = ramp([1.0, 0.0, 0.0]);
        for resampling in [Resampling::Nearest, Resampling::Linear] {
            let options = CompareOptions {
                resampling,
                ..CompareOptions::default()
            };
            let c = compare((&a).into(), (&b).into(), &options).unwrap();
            let m = c.metrics.as_ref().unwrap();
            assert_eq!(c.covered_first, 1000, "{resampling:?}");
            assert_eq!(c.covered_second, 950, "{resampling:?}");
            assert_eq!(c.overlap, 950);
            assert_eq!(c.union, 1000);
            assert_relative_eq!(c.dice, 2.0 * 950.0 / 1950.0, epsilon = 1e-15);
            assert_relative_eq!(c.jaccard, 0.95, epsilon = 1e-15);
            assert_relative_eq!(m.mae, 3.0, epsilon = 1e-12);
            assert_relative_eq!(m.rmse, 3.0, epsilon = 1e-12);
            assert_relative_eq!(m.bias, 3.0, epsilon = 1e-12);
            assert_relative_eq!(m.max_abs_difference, 3.0, epsilon = 1e-12);
            assert_relative_eq!(m.ncc.unwrap(), 1.0, epsilon = 1e-12);
            assert_eq!(m.within_tolerance, 0.0);
            assert_eq!(c.inside_both, 950);
        }
        let loose = CompareOptions {
            tolerance: 3.0,
            ..CompareOptions::default()
        };
        let c = compare((&a).into(), (&b).into(), &loose).unwrap();
        assert_eq!(c.metrics.unwrap().within_tolerance, 1.0);
    }

    #[test]
    fn half_voxel_shift_interpolates_half_a_step() {
        // Trilinear at half a voxel: b(p) = 10 + 3 (i - 0.5), so a - b = 1.5 on i = 1..19.
        let a = ramp([0.0, 0.0, 0.0]);
        let b = ramp([0.5, 0.0, 0.0]);
        let c = compare((&a).into(), (&b).into(), &CompareOptions::default()).unwrap();
        let m = c.metrics.unwrap();
        assert_eq!(c.overlap, 950);
        assert_relative_eq!(m.mae, 1.5, epsilon = 1e-12);
        assert_relative_eq!(m.rmse, 1.5, epsilon = 1e-12);
        assert_relative_eq!(m.ncc.unwrap(), 1.0, epsilon = 1e-12);
        assert_eq!(m.within_tolerance, 1.0);
    }

    #[test]
    fn linear_resampling_does_not_blend_data_with_background() {
        // b has a hole (0) at x = 10: trilinear samples between 9 and 10 or 10 and 11 are not covered.
        let a = ramp([0.0, 0.0, 0.0]);
        let mut b = ramp([0.5, 0.0, 0.0]);
        for n in 0..b.voxels.len() {
            if n % 20 == 10 {
                b.voxels[n] = 0;
            }
        }
        let c = compare((&a).into(), (&b).into(), &CompareOptions::default()).unwrap();
        // a's i = 10 reads b between its 9 and 10, a's 11 between 10 and 11: both uncovered.
        assert_eq!(c.covered_second, 950 - 100);
        assert_relative_eq!(c.metrics.unwrap().mae, 1.5, epsilon = 1e-12);
    }

    #[test]
    fn linear_maps_and_inversions_give_ncc_plus_and_minus_one() {
        let a = pattern(geometry([0.0; 3], 1.0, [9, 8, 6]));
        let scaled: Vec<f64> = a.voxels.iter().map(|&v| 2.0 * f64::from(v) + 5.0).collect();
        let inverted: Vec<f32> = a.voxels.iter().map(|&v| 300.0 - f32::from(v)).collect();
        let second = |values| VolumeView {
            geometry: &a.geometry,
            values,
        };
        let c = compare(
            (&a).into(),
            second(VoxelValues::F64(&scaled)),
            &CompareOptions::default(),
        )
        .unwrap();
        let m = c.metrics.unwrap();
        assert_relative_eq!(m.ncc.unwrap(), 1.0, epsilon = 1e-12);
        assert_relative_eq!(m.bias, -(m.mean_first + 5.0), epsilon = 1e-9);
        // The inverted copy is > 0 everywhere, so it also covers the border voxels a leaves at 0.
        let c = compare(
            (&a).into(),
            second(VoxelValues::F32(&inverted)),
            &CompareOptions::default(),
        )
        .unwrap();
        assert_eq!(c.covered_second, c.voxels);
        assert_relative_eq!(c.metrics.unwrap().ncc.unwrap(), -1.0, epsilon = 1e-12);
    }

    #[test]
    fn a_rotated_lattice_holding_the_same_physical_volume_agrees_exactly() {
        // b's i axis is a's y, b's j axis is a's -x: the same voxel centres, listed in another order.
        let a = pattern(geometry([3.0, -2.0, 1.0], 0.5, [8, 6, 4]));
        let direction =
            Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2).into_inner();
        assert_relative_eq!(direction * Vector3::x(), Vector3::y(), epsilon = 1e-15);
        let origin = a.geometry.voxel_centre_mm(7.0, 0.0, 0.0);
        let gb = VolumeGeometry::with_direction(origin, Vector3::repeat(0.5), [6, 8, 4], direction).unwrap();
        let mut voxels = vec![0u8; 192];
        for k in 0..4 {
            for j in 0..8 {
                for i in 0..6 {
                    // b(i, j, k) is at origin + 0.5 (i y - j x) = a(7 - j, i, k).
                    voxels[gb.index(i, j, k)] = a.get(7 - j, i, k).unwrap();
                }
            }
        }
        let b = Volume { geometry: gb, voxels };
        for grid in [CompareGrid::First, CompareGrid::Second] {
            let options = CompareOptions {
                grid: grid.clone(),
                ..CompareOptions::default()
            };
            let c = compare((&a).into(), (&b).into(), &options).unwrap();
            let m = c.metrics.unwrap();
            assert_eq!(c.overlap, 6 * 4 * 2, "{grid:?}");
            assert_eq!(m.max_abs_difference, 0.0, "{grid:?}");
            assert_eq!(c.covered_first, c.covered_second);
        }
    }

    #[test]
    fn explicit_grid_outside_both_has_no_overlap_and_bad_input_is_refused() {
        let a = ramp([0.0; 3]);
        let far = CompareOptions {
            grid: CompareGrid::Explicit(geometry([1000.0, 0.0, 0.0], 1.0, [3, 3, 3])),
            ..CompareOptions::default()
        };
        let c = compare((&a).into(), (&a).into(), &far).unwrap();
        assert_eq!((c.overlap, c.inside_both, c.covered_first), (0, 0, 0));
        assert!(c.metrics.is_none());
        assert_eq!((c.dice, c.within_tolerance_all), (0.0, 0.0));
        assert!(c.table("a", "b").contains("none (no overlap)"));

        let short = VolumeView {
            geometry: &a.geometry,
            values: VoxelValues::U8(&a.voxels[..10]),
        };
        assert_eq!(
            compare((&a).into(), short, &CompareOptions::default()).unwrap_err(),
            CompareError::SizeMismatch {
                which: "second",
                expected: 1000,
                found: 10
            }
        );
        let nan = CompareOptions {
            tolerance: f64::NAN,
            ..CompareOptions::default()
        };
        assert!(matches!(
            compare((&a).into(), (&a).into(), &nan),
            Err(CompareError::BadOption {
                name: "tolerance",
                ..
            })
        ));
    }
}
