//! PLUS's automatic output extent (`vtkIGSIOVolumeReconstructor::SetOutputExtentFromFrameList`).
//!
//! ```text
//!  corners of every valid frame's clip rectangle --reference_from_image--> reference (mm)
//!  origin = min corner;  extent_d = round((max_d - origin_d) / spacing_d);  dims = extent + 1
//! ```

use nalgebra::{Vector3, Vector4};

use super::CompoundError;
use super::job::FramePlacement;
use crate::frame::{TrackedFrame, pose_is_usable};
use crate::geometry::VolumeGeometry;

/// The geometry PLUS chooses for `frames` (every valid frame, whatever `SkipInterval` says, as PLUS
/// does). `clip` is the effective clip rectangle; `recompute_spacing_z` is PLUS's
/// `RecomputeOutputSpacing` (stretch the z spacing so the frames fill whole voxels).
pub fn plus_auto_geometry(
    frames: &[TrackedFrame],
    spacing_mm: [f64; 3],
    clip: Option<([i32; 2], [i32; 2])>,
    recompute_spacing_z: bool,
) -> Result<VolumeGeometry, CompoundError> {
    plus_auto_geometry_of(
        frames.iter().map(FramePlacement::of),
        spacing_mm,
        clip,
        recompute_spacing_z,
    )
}

/// [`plus_auto_geometry`] from the frames' placements alone (sizes, poses, validity): the extent needs
/// no pixels.
pub fn plus_auto_geometry_of(
    placements: impl IntoIterator<Item = FramePlacement>,
    spacing_mm: [f64; 3],
    clip: Option<([i32; 2], [i32; 2])>,
    recompute_spacing_z: bool,
) -> Result<VolumeGeometry, CompoundError> {
    let mut lo = Vector3::repeat(f64::MAX);
    let mut hi = Vector3::repeat(f64::MIN);
    let mut used = 0usize;
    for frame in placements
        .into_iter()
        .filter(|f| f.valid && pose_is_usable(&f.reference_from_image))
    {
        for (x, y) in clip_corners(frame.width, frame.height, clip) {
            let p = frame.reference_from_image * Vector4::new(x, y, 0.0, 1.0);
            for axis in 0..3 {
                lo[axis] = lo[axis].min(p[axis]);
                hi[axis] = hi[axis].max(p[axis]);
            }
        }
        used += 1;
    }
    if used == 0 {
        return Err(CompoundError::NoValidFrames);
    }
    let mut spacing = Vector3::from(spacing_mm);
    if spacing.iter().any(|s| !s.is_finite() || *s <= 0.0) {
        return Err(CompoundError::Geometry(
            crate::geometry::GeometryError::BadSpacing(spacing_mm),
        ));
    }
    let mut dims = [0u32; 3];
    for axis in 0..3 {
        let span = hi[axis] - lo[axis];
        if recompute_spacing_z && axis == 2 {
            let whole = (span / spacing[axis]).floor();
            if whole >= 1.0 {
                spacing[axis] = span / whole;
            }
        }
        let extent = (span / spacing[axis]).round();
        if !(0.0..f64::from(u32::MAX - 1)).contains(&extent) {
            return Err(CompoundError::Geometry(
                crate::geometry::GeometryError::TooLarge {
                    dims: [u32::MAX; 3],
                    needed_bytes: u128::MAX,
                    cap_bytes: crate::geometry::DEFAULT_MAX_VOLUME_BYTES,
                },
            ));
        }
        dims[axis] = extent as u32 + 1;
    }
    Ok(VolumeGeometry::new(lo, spacing, dims)?)
}

/// The pixel coordinates of the corners of a `width` x `height` frame's clip rectangle (the whole frame
/// without one), as PLUS bounds a frame: the rectangle's far edge is `origin + size`, within the frame.
pub(crate) fn clip_corners(width: u32, height: u32, clip: Option<([i32; 2], [i32; 2])>) -> [(f64, f64); 4] {
    let (w, h) = (f64::from(width), f64::from(height));
    let (mut min_x, mut max_x, mut min_y, mut max_y) = (0.0, w - 1.0, 0.0, h - 1.0);
    if let Some((origin, size)) = clip {
        min_x = f64::max(min_x, f64::from(origin[0]));
        max_x = f64::min(max_x, f64::from(origin[0] + size[0]));
        min_y = f64::max(min_y, f64::from(origin[1]));
        max_y = f64::min(max_y, f64::from(origin[1] + size[1]));
    }
    [(min_x, min_y), (min_x, max_y), (max_x, min_y), (max_x, max_y)]
}
