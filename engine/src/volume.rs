//! A u8 voxel volume on a [`VolumeGeometry`], x fastest, then y, then z (the order of MetaImage and NRRD files).

use crate::geometry::VolumeGeometry;

/// A compounded (or loaded) volume.
#[derive(Debug, Clone, PartialEq)]
pub struct Volume {
    /// Where the voxels are.
    pub geometry: VolumeGeometry,
    /// One byte per voxel, `geometry.voxel_count()` of them.
    pub voxels: Vec<u8>,
}

impl Volume {
    /// A volume of zeros.
    pub fn zeros(geometry: VolumeGeometry) -> Self {
        let n =
            usize::try_from(geometry.voxel_count()).expect("voxel count was checked against the memory cap");
        Self {
            geometry,
            voxels: vec![0; n],
        }
    }

    /// The voxel at `(i, j, k)`, or `None` outside the volume.
    pub fn get(&self, i: u32, j: u32, k: u32) -> Option<u8> {
        let [nx, ny, nz] = self.geometry.dims;
        (i < nx && j < ny && k < nz).then(|| self.voxels[self.geometry.index(i, j, k)])
    }
}
