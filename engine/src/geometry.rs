//! The output lattice: origin, spacing, dimensions and direction of a voxel volume.
//!
//! ```text
//! p_in_reference = origin_mm + direction * diag(spacing_mm) * (i, j, k)
//! ```
//! Voxel centres sit at integer indices; index `(0, 0, 0)` is at `origin_mm` (ITK/PLUS convention).

use nalgebra::{Matrix3, Matrix4, Vector3};

/// Why a geometry is unusable.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GeometryError {
    /// Spacing must be finite and positive.
    #[error("voxel spacing must be finite and positive, got {0:?} mm")]
    BadSpacing([f64; 3]),
    /// Origin must be finite.
    #[error("volume origin must be finite, got {0:?} mm")]
    BadOrigin([f64; 3]),
    /// Every dimension must be at least 1.
    #[error("volume dimensions must be at least 1 voxel, got {0:?}")]
    EmptyDims([u32; 3]),
    /// The direction matrix must be a rotation (orthonormal, det = +1).
    #[error("volume direction matrix is not a rotation")]
    BadDirection,
    /// The volume would need more memory than allowed.
    #[error(
        "a {dims:?} volume needs {needed_bytes} bytes, over the cap of {cap_bytes} bytes (use a coarser spacing or raise the cap)"
    )]
    TooLarge {
        /// Requested dimensions.
        dims: [u32; 3],
        /// Bytes it would take.
        needed_bytes: u128,
        /// The configured cap.
        cap_bytes: u128,
    },
}

/// Default cap on the memory of one volume and its working buffers: 8 GiB.
pub const DEFAULT_MAX_VOLUME_BYTES: u128 = 8 << 30;

/// Where the voxels are in the reference space.
#[derive(Debug, Clone, PartialEq)]
pub struct VolumeGeometry {
    /// Centre of voxel (0, 0, 0), mm.
    pub origin_mm: Vector3<f64>,
    /// Distance between voxel centres along i, j, k, mm.
    pub spacing_mm: Vector3<f64>,
    /// Number of voxels along i, j, k.
    pub dims: [u32; 3],
    /// Columns are the directions of the i, j, k axes in the reference space.
    pub direction: Matrix3<f64>,
}

impl VolumeGeometry {
    /// An axis-aligned geometry, checked.
    pub fn new(
        origin_mm: Vector3<f64>,
        spacing_mm: Vector3<f64>,
        dims: [u32; 3],
    ) -> Result<Self, GeometryError> {
        Self::with_direction(origin_mm, spacing_mm, dims, Matrix3::identity())
    }

    /// A geometry with a direction matrix, checked.
    pub fn with_direction(
        origin_mm: Vector3<f64>,
        spacing_mm: Vector3<f64>,
        dims: [u32; 3],
        direction: Matrix3<f64>,
    ) -> Result<Self, GeometryError> {
        if spacing_mm.iter().any(|s| !s.is_finite() || *s <= 0.0) {
            return Err(GeometryError::BadSpacing(spacing_mm.into()));
        }
        if origin_mm.iter().any(|o| !o.is_finite()) {
            return Err(GeometryError::BadOrigin(origin_mm.into()));
        }
        if dims.contains(&0) {
            return Err(GeometryError::EmptyDims(dims));
        }
        let orthonormal = (direction.transpose() * direction - Matrix3::identity())
            .abs()
            .max()
            < 1e-6;
        if !orthonormal || direction.determinant() < 0.0 {
            return Err(GeometryError::BadDirection);
        }
        Ok(Self {
            origin_mm,
            spacing_mm,
            dims,
            direction,
        })
    }

    /// Number of voxels.
    pub fn voxel_count(&self) -> u64 {
        self.dims.iter().map(|&d| u64::from(d)).product()
    }

    /// Fails when `bytes_per_voxel` bytes for every voxel would exceed `cap_bytes`.
    pub fn check_memory(&self, bytes_per_voxel: u64, cap_bytes: u128) -> Result<(), GeometryError> {
        let needed_bytes = u128::from(self.voxel_count()) * u128::from(bytes_per_voxel);
        if needed_bytes > cap_bytes {
            return Err(GeometryError::TooLarge {
                dims: self.dims,
                needed_bytes,
                cap_bytes,
            });
        }
        Ok(())
    }

    /// Linear index of voxel `(i, j, k)`, x fastest.
    pub fn index(&self, i: u32, j: u32, k: u32) -> usize {
        let [nx, ny, _] = self.dims;
        (k as usize * ny as usize + j as usize) * nx as usize + i as usize
    }

    /// Maps voxel indices to reference millimetres.
    pub fn reference_from_volume(&self) -> Matrix4<f64> {
        let linear = self.direction * Matrix3::from_diagonal(&self.spacing_mm);
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&linear);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.origin_mm);
        m
    }

    /// Maps reference millimetres to (continuous) voxel indices.
    pub fn volume_from_reference(&self) -> Matrix4<f64> {
        let inv_linear =
            Matrix3::from_diagonal(&self.spacing_mm.map(|s| 1.0 / s)) * self.direction.transpose();
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&inv_linear);
        m.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&(-(inv_linear * self.origin_mm)));
        m
    }

    /// Centre of voxel `(i, j, k)` in reference millimetres.
    pub fn voxel_centre_mm(&self, i: f64, j: f64, k: f64) -> Vector3<f64> {
        self.origin_mm + self.direction * self.spacing_mm.component_mul(&Vector3::new(i, j, k))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn reference_and_volume_transforms_are_inverse() {
        let rot = nalgebra::Rotation3::from_euler_angles(0.1, -0.2, 0.3).into_inner();
        let g = VolumeGeometry::with_direction(
            Vector3::new(-74.5, 165.6, 29.1),
            Vector3::new(0.5, 0.25, 1.0),
            [10, 20, 30],
            rot,
        )
        .unwrap();
        let round_trip = g.volume_from_reference() * g.reference_from_volume();
        assert_relative_eq!(round_trip, Matrix4::identity(), epsilon = 1e-12);
        let c = g.voxel_centre_mm(3.0, 4.0, 5.0);
        let back = g.volume_from_reference() * c.push(1.0);
        assert_relative_eq!(back.xyz(), Vector3::new(3.0, 4.0, 5.0), epsilon = 1e-9);
    }

    #[test]
    fn rejects_bad_geometry_and_oversized_volumes() {
        let o = Vector3::zeros();
        assert!(matches!(
            VolumeGeometry::new(o, Vector3::new(0.0, 1.0, 1.0), [1, 1, 1]),
            Err(GeometryError::BadSpacing(_))
        ));
        assert!(matches!(
            VolumeGeometry::new(o, Vector3::repeat(1.0), [1, 0, 1]),
            Err(GeometryError::EmptyDims(_))
        ));
        let g = VolumeGeometry::new(o, Vector3::repeat(0.1), [4000, 4000, 4000]).unwrap();
        assert!(matches!(
            g.check_memory(8, DEFAULT_MAX_VOLUME_BYTES),
            Err(GeometryError::TooLarge { .. })
        ));
        assert_eq!(g.voxel_count(), 64_000_000_000);
    }
}
