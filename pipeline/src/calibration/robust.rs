//! Outlier-robust rigid fit: least median of squares over minimal (3-pair) subsets, then iterated
//! least squares on the inliers.
//!
//! 1. Every 3-pair subset (or `max_subsets` of them drawn by a seeded generator when there are more)
//!    gives a candidate; the one with the smallest median residual wins (`LMedS`: breaks down only
//!    when half the pairs or more are wrong).
//! 2. The noise scale from that median: for isotropic Gaussian noise of standard deviation `s` per
//!    axis the residual norm has median `1.538 s`; with Rousseeuw's small-sample factor
//!    `1 + 5 / (n - 3)`.
//! 3. Inliers: residual `<= max(floor_mm, 4.03 s)` (4.03 = sqrt of the 99.9 % quantile of chi-square
//!    with 3 degrees of freedom). Refit on the inliers, re-estimate `s` from their residuals
//!    (`sum r^2 / (3 n_in - 6)` per axis), and repeat until the inlier set is stable.

use nalgebra::{Isometry3, Point3};

use super::rigid::{RigidFitError, check_geometry, fit_rigid_unchecked, residuals_mm};

/// Median of the residual norm for unit isotropic Gaussian noise in 3D (chi with 3 dof).
const CHI3_MEDIAN: f64 = 1.538;
/// sqrt(chi-square 3 dof, 99.9 %): with real (anisotropic) noise the 99 % bound drops a few
/// per cent of good pairs.
const CHI3_999: f64 = 4.033;

/// Settings of [`fit_rigid_robust`].
#[derive(Debug, Clone, PartialEq)]
pub struct RobustParams {
    /// Smallest inlier threshold, mm: noise-free data must not reject pairs over rounding.
    pub floor_mm: f64,
    /// Pairs that must remain inliers (at least 4, so one residual checks the fit).
    pub min_inliers: usize,
    /// Most 3-pair subsets tried; beyond that they are drawn at random (seeded).
    pub max_subsets: usize,
    /// Seed of the subset draw.
    pub seed: u64,
}

impl Default for RobustParams {
    fn default() -> Self {
        Self {
            floor_mm: 1.0,
            min_inliers: 4,
            max_subsets: 2000,
            seed: 0x006d_6172_7573,
        }
    }
}

/// Result of [`fit_rigid_robust`].
#[derive(Debug, Clone)]
pub struct RobustFit {
    /// `to_from_from`, least squares on the inliers.
    pub transform: Isometry3<f64>,
    /// Residual of every pair under `transform`, mm.
    pub residuals_mm: Vec<f64>,
    /// Whether each pair is an inlier.
    pub inliers: Vec<bool>,
    /// Estimated noise per axis, mm.
    pub noise_sd_mm: f64,
    /// The final inlier threshold, mm.
    pub threshold_mm: f64,
}

/// Errors of the robust fit: a rigid-fit error, or too many outliers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RobustFitError {
    /// The input cannot be fitted at all.
    #[error(transparent)]
    Rigid(#[from] RigidFitError),
    /// After rejecting outliers fewer than `needed` pairs agree.
    #[error(
        "only {inliers} of {total} point pairs agree on one rigid transform (threshold {threshold_mm:.2} mm); at least {needed} are needed"
    )]
    TooFewInliers {
        /// Inliers found.
        inliers: usize,
        /// Pairs given.
        total: usize,
        /// Inliers needed.
        needed: usize,
        /// The inlier threshold, mm.
        threshold_mm: f64,
    },
}

/// The robust fit of the module documentation. Validates like [`super::rigid::fit_rigid`] with
/// `params.min_inliers` as the minimum count.
pub fn fit_rigid_robust(
    from: &[Point3<f64>],
    to: &[Point3<f64>],
    params: &RobustParams,
) -> Result<RobustFit, RobustFitError> {
    let needed = params.min_inliers.max(4);
    if from.len() != to.len() {
        return Err(RigidFitError::CountMismatch {
            from: from.len(),
            to: to.len(),
        }
        .into());
    }
    if from.len() < needed {
        return Err(RigidFitError::TooFewPoints {
            found: from.len(),
            needed,
        }
        .into());
    }
    check_geometry(from, "first")?;
    check_geometry(to, "second")?;
    let n = from.len();

    let mut best: Option<(f64, Isometry3<f64>)> = None;
    for subset in subsets(n, params.max_subsets, params.seed) {
        let f: Vec<Point3<f64>> = subset.iter().map(|&i| from[i]).collect();
        let t: Vec<Point3<f64>> = subset.iter().map(|&i| to[i]).collect();
        if check_geometry(&f, "first").is_err() || check_geometry(&t, "second").is_err() {
            continue;
        }
        let candidate = fit_rigid_unchecked(&f, &t);
        let median = median(&residuals_mm(&candidate, from, to));
        if best.as_ref().is_none_or(|(m, _)| median < *m) {
            best = Some((median, candidate));
        }
    }
    // check_geometry passed on the whole set, so a non-collinear triple exists; if every drawn
    // subset was degenerate, start from the plain least-squares fit instead.
    let (median_mm, mut transform) = best.unwrap_or_else(|| {
        let fit = fit_rigid_unchecked(from, to);
        (median(&residuals_mm(&fit, from, to)), fit)
    });
    let mut noise_sd_mm = (1.0 + 5.0 / (n as f64 - 3.0)) * median_mm / CHI3_MEDIAN;
    let mut threshold_mm = params.floor_mm.max(CHI3_999 * noise_sd_mm);
    let mut residuals = residuals_mm(&transform, from, to);
    let mut inliers: Vec<bool> = residuals.iter().map(|&r| r <= threshold_mm).collect();
    for _ in 0..20 {
        let count = inliers.iter().filter(|&&b| b).count();
        if count < 3 {
            break;
        }
        let (f, t): (Vec<Point3<f64>>, Vec<Point3<f64>>) = from
            .iter()
            .zip(to)
            .zip(&inliers)
            .filter(|(_, keep)| **keep)
            .map(|((f, t), _)| (*f, *t))
            .unzip();
        if check_geometry(&f, "first").is_err() || check_geometry(&t, "second").is_err() {
            break;
        }
        transform = fit_rigid_unchecked(&f, &t);
        residuals = residuals_mm(&transform, from, to);
        let inlier_sq: f64 = residuals
            .iter()
            .zip(&inliers)
            .filter(|(_, k)| **k)
            .map(|(r, _)| r * r)
            .sum();
        let dof = (3 * count).saturating_sub(6).max(1) as f64;
        noise_sd_mm = (inlier_sq / dof).sqrt();
        threshold_mm = params.floor_mm.max(CHI3_999 * noise_sd_mm);
        let next: Vec<bool> = residuals.iter().map(|&r| r <= threshold_mm).collect();
        if next == inliers {
            break;
        }
        inliers = next;
    }
    let count = inliers.iter().filter(|&&b| b).count();
    if count < needed {
        return Err(RobustFitError::TooFewInliers {
            inliers: count,
            total: n,
            needed,
            threshold_mm,
        });
    }
    Ok(RobustFit {
        transform,
        residuals_mm: residuals,
        inliers,
        noise_sd_mm,
        threshold_mm,
    })
}

fn median(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let m = sorted.len() / 2;
    if sorted.len() % 2 == 1 {
        sorted[m]
    } else {
        0.5 * (sorted[m - 1] + sorted[m])
    }
}

/// All 3-subsets of `0..n` when there are at most `max` of them, else `max` random distinct triples.
fn subsets(n: usize, max: usize, seed: u64) -> Vec<[usize; 3]> {
    let total = n * n.saturating_sub(1) * n.saturating_sub(2) / 6;
    if total <= max {
        let mut all = Vec::with_capacity(total);
        for a in 0..n {
            for b in (a + 1)..n {
                for c in (b + 1)..n {
                    all.push([a, b, c]);
                }
            }
        }
        return all;
    }
    let mut state = seed;
    let mut next = |bound: usize| {
        // splitmix64: a small, well-mixed deterministic generator; bias of `% bound` is negligible here.
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) % bound as u64) as usize
    };
    let mut drawn = Vec::with_capacity(max);
    while drawn.len() < max {
        let (a, b, c) = (next(n), next(n), next(n));
        if a != b && b != c && a != c {
            drawn.push([a, b, c]);
        }
    }
    drawn
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn subsets_enumerate_or_sample() {
        assert_eq!(subsets(5, 100, 1).len(), 10);
        let sampled = subsets(40, 50, 1);
        assert_eq!(sampled.len(), 50);
        assert!(
            sampled
                .iter()
                .all(|s| s[0] != s[1] && s[1] != s[2] && s[0] != s[2] && s.iter().all(|&i| i < 40))
        );
    }

    #[test]
    fn a_gross_outlier_is_rejected() {
        let truth = Isometry3::new(Vector3::new(5.0, 6.0, 7.0), Vector3::new(0.1, 0.2, 0.3));
        let from: Vec<Point3<f64>> = (0..8)
            .map(|i| {
                let i = f64::from(i);
                Point3::new(30.0 * i.cos(), 40.0 * (1.3 * i).sin(), 10.0 * i)
            })
            .collect();
        let mut to: Vec<Point3<f64>> = from.iter().map(|p| truth * p).collect();
        to[5].x += 25.0;
        let fit = fit_rigid_robust(&from, &to, &RobustParams::default()).expect("fit");
        assert_eq!(fit.inliers.iter().filter(|&&b| !b).count(), 1);
        assert!(!fit.inliers[5]);
        assert!((fit.transform.translation.vector - truth.translation.vector).norm() < 1e-9);
    }
}
