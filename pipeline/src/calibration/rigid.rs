//! Least-squares rigid fit of paired points (paper Eq. 1): the rotation and translation that
//! minimise `sum |to_from_from * p_from - p_to|^2`, by the SVD method of Arun / Umeyama with the
//! reflection correction, so the result is always a proper rotation.
//!
//! Which point sets are rejected (and why):
//! - fewer pairs than the caller's minimum (the fit itself needs 3; `marus calibrate` and
//!   `marus register` ask for 4, so that at least one residual checks the fit);
//! - any NaN or infinite coordinate;
//! - coincident points (all within 1e-6 mm of their centroid);
//! - collinear points: the RMS distance from the best-fit line below 0.5 mm, or below 2 % of the
//!   RMS spread along that line. A rotation about that line is then set by noise alone.
//!
//! Coplanar point sets (e.g. markers on the skin, corners of one chessboard) are accepted: three
//! non-collinear points fix a rigid transform. (The paper asks for non-coplanar calibration points;
//! that matters for its ICP formulation without known pairing, not for paired least squares.)

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};

/// RMS distance from the best-fit line below which a point set counts as collinear, mm.
pub const MIN_LINE_SPREAD_MM: f64 = 0.5;
/// ... or below this fraction of the spread along the line.
pub const MIN_LINE_SPREAD_RATIO: f64 = 0.02;

/// Why a rigid fit is impossible.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RigidFitError {
    /// The two sets differ in size.
    #[error("{from} points in the first set but {to} in the second; the points must be paired one to one")]
    CountMismatch {
        /// Size of the first set.
        from: usize,
        /// Size of the second set.
        to: usize,
    },
    /// Not enough pairs.
    #[error("{found} point pairs; at least {needed} are needed")]
    TooFewPoints {
        /// Pairs given.
        found: usize,
        /// Pairs needed.
        needed: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("point {index} of the {set} set is not finite: {point:?}")]
    NonFinite {
        /// "first" or "second".
        set: &'static str,
        /// Index of the point.
        index: usize,
        /// The point.
        point: [f64; 3],
    },
    /// All points at one place.
    #[error("the points of the {set} set coincide (spread {spread_mm:.2e} mm); no rotation can be fitted")]
    Coincident {
        /// "first" or "second".
        set: &'static str,
        /// RMS distance from the centroid, mm.
        spread_mm: f64,
    },
    /// All points on one line.
    #[error(
        "the points of the {set} set are collinear (RMS {off_line_mm:.2} mm off their best line, {along_line_mm:.1} mm along it); the rotation about that line is undetermined"
    )]
    Collinear {
        /// "first" or "second".
        set: &'static str,
        /// RMS distance from the best-fit line, mm.
        off_line_mm: f64,
        /// RMS spread along the line, mm.
        along_line_mm: f64,
    },
}

/// Checks the point set against the rejection rules of the module documentation.
pub fn check_geometry(points: &[Point3<f64>], set: &'static str) -> Result<(), RigidFitError> {
    if let Some((index, p)) = points
        .iter()
        .enumerate()
        .find(|(_, p)| !p.coords.iter().all(|c| c.is_finite()))
    {
        return Err(RigidFitError::NonFinite {
            set,
            index,
            point: [p.x, p.y, p.z],
        });
    }
    let centroid = centroid(points);
    let scatter = points.iter().fold(Matrix3::zeros(), |acc, p| {
        let d = p - centroid;
        acc + d * d.transpose()
    }) / points.len().max(1) as f64;
    let mut eigenvalues: Vec<f64> = scatter
        .symmetric_eigenvalues()
        .iter()
        .map(|v| v.max(0.0))
        .collect();
    eigenvalues.sort_by(|a, b| b.total_cmp(a));
    let along = eigenvalues[0].sqrt();
    // The RMS distance from the principal line combines the two minor axes.
    let off = (eigenvalues[1] + eigenvalues[2]).sqrt();
    if along + off < 1e-6 {
        return Err(RigidFitError::Coincident {
            set,
            spread_mm: along + off,
        });
    }
    if off < MIN_LINE_SPREAD_MM || off < MIN_LINE_SPREAD_RATIO * along {
        return Err(RigidFitError::Collinear {
            set,
            off_line_mm: off,
            along_line_mm: along,
        });
    }
    Ok(())
}

/// Mean of the points (the origin for an empty set).
pub fn centroid(points: &[Point3<f64>]) -> Point3<f64> {
    if points.is_empty() {
        return Point3::origin();
    }
    Point3::from(points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / points.len() as f64)
}

/// `to_from_from` minimising the summed squared distances, after validating both sets
/// (at least `min_points` pairs, see the module documentation).
pub fn fit_rigid(
    from: &[Point3<f64>],
    to: &[Point3<f64>],
    min_points: usize,
) -> Result<Isometry3<f64>, RigidFitError> {
    if from.len() != to.len() {
        return Err(RigidFitError::CountMismatch {
            from: from.len(),
            to: to.len(),
        });
    }
    let needed = min_points.max(3);
    if from.len() < needed {
        return Err(RigidFitError::TooFewPoints {
            found: from.len(),
            needed,
        });
    }
    check_geometry(from, "first")?;
    check_geometry(to, "second")?;
    Ok(fit_rigid_unchecked(from, to))
}

/// The SVD fit without validation: callers guarantee at least three non-collinear finite pairs
/// (degenerate input gives *a* proper rotation, just not a meaningful one).
pub fn fit_rigid_unchecked(from: &[Point3<f64>], to: &[Point3<f64>]) -> Isometry3<f64> {
    let (from_centroid, to_centroid) = (centroid(from), centroid(to));
    let covariance = from.iter().zip(to).fold(Matrix3::zeros(), |acc, (f, t)| {
        acc + (t - to_centroid) * (f - from_centroid).transpose()
    });
    let rotation = proper_rotation_from_covariance(&covariance);
    let translation = to_centroid.coords - rotation * from_centroid.coords;
    Isometry3::from_parts(Translation3::from(translation), rotation)
}

/// The rotation `R` maximising `trace(R^T C)` for `C = sum (t - t0)(f - f0)^T`: `U diag(1, 1, d) V^T`
/// with `d = sign(det(U V^T))`, which flips the weakest axis instead of returning a reflection.
fn proper_rotation_from_covariance(covariance: &Matrix3<f64>) -> UnitQuaternion<f64> {
    let svd = covariance.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return UnitQuaternion::identity();
    };
    // nalgebra does not sort singular values: flip the column of the smallest one.
    let weakest = svd.singular_values.imin();
    let mut correction = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        correction[(weakest, weakest)] = -1.0;
    }
    let rotation = u * correction * v_t;
    UnitQuaternion::from_matrix(&rotation)
}

/// Distances `|to_from_from * from_i - to_i|`, mm.
pub fn residuals_mm(to_from_from: &Isometry3<f64>, from: &[Point3<f64>], to: &[Point3<f64>]) -> Vec<f64> {
    from.iter()
        .zip(to)
        .map(|(f, t)| (to_from_from * f - t).norm())
        .collect()
}

/// Root mean square of `values`.
pub fn rms(values: &[f64]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn cloud() -> Vec<Point3<f64>> {
        vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(100.0, 0.0, 5.0),
            Point3::new(0.0, 80.0, -3.0),
            Point3::new(60.0, 50.0, 40.0),
            Point3::new(-30.0, 20.0, 10.0),
        ]
    }

    #[test]
    fn exact_transform_is_recovered() {
        let truth = Isometry3::new(Vector3::new(10.0, -20.0, 300.0), Vector3::new(0.3, -1.2, 2.0));
        let from = cloud();
        let to: Vec<_> = from.iter().map(|p| truth * p).collect();
        let fit = fit_rigid(&from, &to, 4).expect("well posed");
        assert!((fit.translation.vector - truth.translation.vector).norm() < 1e-9);
        assert!(fit.rotation.angle_to(&truth.rotation) < 1e-9);
    }

    #[test]
    fn mirrored_data_still_gives_a_rotation() {
        // A mirror image cannot be matched by a rotation; the fit must still return one (det +1).
        let from = cloud();
        let to: Vec<_> = from.iter().map(|p| Point3::new(-p.x, p.y, p.z)).collect();
        let fit = fit_rigid(&from, &to, 4).expect("well posed");
        let det = fit.rotation.to_rotation_matrix().matrix().determinant();
        assert!((det - 1.0).abs() < 1e-12, "{det}");
    }

    #[test]
    fn planar_points_are_fine_and_degenerate_ones_rejected() {
        let planar: Vec<_> = cloud().iter().map(|p| Point3::new(p.x, p.y, 0.0)).collect();
        let truth = Isometry3::new(Vector3::new(1.0, 2.0, 3.0), Vector3::new(0.2, 0.1, -0.4));
        let moved: Vec<_> = planar.iter().map(|p| truth * p).collect();
        let fit = fit_rigid(&planar, &moved, 4).expect("coplanar is well posed");
        assert!(fit.rotation.angle_to(&truth.rotation) < 1e-9);

        let line: Vec<_> = (0..5)
            .map(|i| Point3::new(f64::from(i) * 20.0, 0.1 * f64::from(i % 2), 0.0))
            .collect();
        assert!(matches!(
            fit_rigid(&line, &line, 4),
            Err(RigidFitError::Collinear { .. })
        ));
        let same = vec![Point3::new(1.0, 1.0, 1.0); 4];
        assert!(matches!(
            fit_rigid(&same, &same, 4),
            Err(RigidFitError::Coincident { .. })
        ));
        assert!(matches!(
            fit_rigid(&planar[..3], &moved[..3], 4),
            Err(RigidFitError::TooFewPoints { found: 3, .. })
        ));
        assert!(matches!(
            fit_rigid(&planar, &moved[..4], 4),
            Err(RigidFitError::CountMismatch { .. })
        ));
        let mut nan = planar.clone();
        nan[2].z = f64::NAN;
        assert!(matches!(
            fit_rigid(&nan, &moved, 4),
            Err(RigidFitError::NonFinite { index: 2, .. })
        ));
    }
}
