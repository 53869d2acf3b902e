//! Per-frame kernel parameters: the frame's pose as PLUS's fixed-point matrix, its gather window, the
//! slabs it touches, and the VNN gather matrix. Computed once on the host in f64, shared by both backends.
//!
//! ```text
//!  volume_from_image = volume_from_reference * reference_from_segment * segment_from_image
//!  fixed(x) = round_half_even(x * 2^14)            (PLUS's fixed::from_float)
//!  position(column, row) = t + row * y_axis + column * x_axis      (exact i32 arithmetic)
//! ```

use nalgebra::{Matrix2, Matrix3, Matrix4, Vector3};

use super::config::{CompoundConfig, Compounding, Method};
use crate::layout::{FIXED_ONE, SplatParams, VNN_ONE, VnnParams};

/// Positions must stay this far inside i32 so that `t + row * y + column * x` cannot overflow, and
/// neither can the difference of two positions (or of a position and a voxel's bounds) that the
/// splat's column ranges take: 2^29 fixed-point units are 32768 voxels.
const FIXED_LIMIT: f64 = (1u64 << 29) as f64;

/// Why a frame contributes nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameSkip {
    /// The frame was marked invalid (tracking or image status not OK).
    Invalid,
    /// The pose is not finite, not affine or singular.
    BadPose,
    /// No pixel of the frame can reach the volume.
    OutsideVolume,
    /// The frame is so far from the volume (or so finely sampled) that fixed-point positions would
    /// overflow; PLUS would wrap around silently here.
    OutOfFixedRange,
    /// Left out by `SkipInterval`.
    SkipInterval,
}

/// The pose-dependent part of a splat dispatch, before the slab is chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SplatFrame {
    /// Parameters with `slab` still unset.
    pub params: SplatParams,
    /// Voxel z range the frame can touch, inclusive (already clipped to the volume).
    pub z_range: [u32; 2],
}

fn to_fixed(x: f64) -> i32 {
    (x * f64::from(FIXED_ONE)).round_ties_even() as i32
}

/// The splat parameters of a frame, or why it contributes nothing. `image` is (width, height, first
/// pool word, first table row).
pub fn splat_frame(
    volume_from_image: &Matrix4<f64>,
    dims: [u32; 3],
    image: [u32; 4],
    config: &CompoundConfig,
) -> Result<SplatFrame, FrameSkip> {
    if volume_from_image.iter().any(|v| !v.is_finite()) {
        return Err(FrameSkip::BadPose);
    }
    let (w, h) = (f64::from(image[0]), f64::from(image[1]));
    let mut x = [0i32; 4];
    let mut y = [0i32; 4];
    let mut t = [0i32; 4];
    for axis in 0..3 {
        let (fx, fy, ft) = (
            volume_from_image[(axis, 0)],
            volume_from_image[(axis, 1)],
            volume_from_image[(axis, 3)],
        );
        let reach = ft.abs() + fx.abs() * (w - 1.0) + fy.abs() * (h - 1.0);
        if reach * f64::from(FIXED_ONE) >= FIXED_LIMIT {
            return Err(FrameSkip::OutOfFixedRange);
        }
        x[axis] = to_fixed(fx);
        y[axis] = to_fixed(fy);
        t[axis] = to_fixed(ft);
    }
    // Corners of the image in voxel units (from the fixed-point matrix, as the kernels see it).
    let corner = |c: f64, r: f64| -> Vector3<f64> {
        Vector3::from_fn(|axis, _| {
            (f64::from(t[axis]) + c * f64::from(x[axis]) + r * f64::from(y[axis])) / f64::from(FIXED_ONE)
        })
    };
    let corners = [
        corner(0.0, 0.0),
        corner(w - 1.0, 0.0),
        corner(0.0, h - 1.0),
        corner(w - 1.0, h - 1.0),
    ];
    let margin = 1.0;
    for axis in 0..3 {
        let lo = corners.iter().map(|c| c[axis]).fold(f64::INFINITY, f64::min) - margin;
        let hi = corners.iter().map(|c| c[axis]).fold(f64::NEG_INFINITY, f64::max) + margin;
        if hi < 0.0 || lo > f64::from(dims[axis]) {
            return Err(FrameSkip::OutsideVolume);
        }
    }
    let z_lo = corners.iter().map(|c| c[2]).fold(f64::INFINITY, f64::min) - margin;
    let z_hi = corners.iter().map(|c| c[2]).fold(f64::NEG_INFINITY, f64::max) + margin;
    let z_range = [
        z_lo.floor().max(0.0) as u32,
        (z_hi.ceil().min(f64::from(dims[2]) - 1.0)).max(0.0) as u32,
    ];

    // Gather window: two pixels that reach one voxel differ by less than `reach` voxels along every
    // axis, so |d| <= reach * |row of pinv(A)|_1 with A = [x_axis y_axis] (voxels per pixel).
    let a = nalgebra::Matrix3x2::from_fn(|r, c| {
        f64::from(if c == 0 { x[r] } else { y[r] }) / f64::from(FIXED_ONE)
    });
    let ata: Matrix2<f64> = a.transpose() * a;
    let Some(inv) = ata.try_inverse() else {
        return Err(FrameSkip::BadPose);
    };
    let pinv = inv * a.transpose();
    let reach = if config.method == Method::Linear { 2.0 } else { 1.0 };
    let window = |row: usize, limit: f64| -> u32 {
        let l1: f64 = pinv.row(row).iter().map(|v| v.abs()).sum();
        (reach * l1).floor().min(limit) as u32 + 1
    };
    // A trilinear MAXIMUM corner takes a pixel only where the pixel is larger than the corner's value,
    // which a 0 never is, so PLUS's paste leaves 0-valued pixels no trace: every backend passes over
    // them (half of a typical frame, its dark outside) as if rejected, with the same result. Nearest
    // MAXIMUM still counts them in a voxel's accumulation, and LATEST and MEAN take them.
    let reject_below = if config.method == Method::Linear && config.compounding == Compounding::Maximum {
        config.mask.reject_below().max(1)
    } else {
        config.mask.reject_below()
    };
    let params = SplatParams {
        volume_from_image_x: x,
        volume_from_image_y: y,
        volume_from_image_t: t,
        dims: [dims[0], dims[1], dims[2], 0],
        slab: [0, 0, 0, 0],
        image,
        window: [window(0, w), window(1, h), 0, 0],
        mode: [
            u32::from(config.method == Method::Linear),
            config.compounding.code(),
            reject_below,
            u32::from(config.optimization == super::config::PlusOptimization::None),
        ],
    };
    Ok(SplatFrame { params, z_range })
}

/// The VNN gather parameters of a frame: the matrix from voxel index to (column, row, distance) and
/// the box of voxels within `max_distance_mm` of the frame. `reference_from_image` already includes the
/// segment correction; `reference_from_volume` is the geometry's.
pub fn vnn_frame(
    reference_from_image: &Matrix4<f64>,
    reference_from_volume: &Matrix4<f64>,
    dims: [u32; 3],
    image: [u32; 4],
    config: &CompoundConfig,
) -> Result<VnnParams, FrameSkip> {
    let c0: Vector3<f64> = reference_from_image.fixed_view::<3, 1>(0, 0).into();
    let c1: Vector3<f64> = reference_from_image.fixed_view::<3, 1>(0, 1).into();
    let origin: Vector3<f64> = reference_from_image.fixed_view::<3, 1>(0, 3).into();
    let normal = c0.cross(&c1);
    if normal.norm().partial_cmp(&1e-12) != Some(std::cmp::Ordering::Greater)
        || reference_from_image.iter().any(|v| !v.is_finite())
    {
        return Err(FrameSkip::BadPose);
    }
    let normal = normal.normalize();
    let b = Matrix3::from_columns(&[c0, c1, normal]);
    let Some(image_from_reference) = b.try_inverse() else {
        return Err(FrameSkip::BadPose);
    };
    let linear = reference_from_volume.fixed_view::<3, 3>(0, 0).into_owned();
    let translation: Vector3<f64> = reference_from_volume.fixed_view::<3, 1>(0, 3).into();
    let m = image_from_reference * linear; // (u, v, w) per voxel index
    let t = image_from_reference * (translation - origin);

    // The box: image corners +- max distance, in voxel indices.
    let (w, h) = (f64::from(image[0]), f64::from(image[1]));
    let volume_from_reference = reference_from_volume.try_inverse().ok_or(FrameSkip::BadPose)?;
    let spacing = Vector3::from_fn(|axis, _| linear.column(axis).norm());
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for (c, r) in [(0.0, 0.0), (w - 1.0, 0.0), (0.0, h - 1.0), (w - 1.0, h - 1.0)] {
        let p = origin + c0 * c + c1 * r;
        let q = volume_from_reference * p.push(1.0);
        for axis in 0..3 {
            let pad = config.vnn_max_distance_mm / spacing[axis] + 1.0;
            lo[axis] = lo[axis].min(q[axis] - pad);
            hi[axis] = hi[axis].max(q[axis] + pad);
        }
    }
    let mut box_min = [0u32; 4];
    let mut box_size = [0u32; 4];
    for axis in 0..3 {
        let a = lo[axis].ceil().max(0.0);
        let z = hi[axis].floor().min(f64::from(dims[axis]) - 1.0);
        if z < a {
            return Err(FrameSkip::OutsideVolume);
        }
        box_min[axis] = a as u32;
        box_size[axis] = (z - a) as u32 + 1;
    }
    // Fixed-point rows; every term over the box must stay inside i32.
    let scale = f64::from(VNN_ONE);
    let mut rows = [[0i32; 4]; 3];
    for r in 0..3 {
        let mut reach = t[r].abs();
        for axis in 0..3 {
            reach += m[(r, axis)].abs() * f64::from(box_min[axis] + box_size[axis]);
        }
        if reach * scale >= FIXED_LIMIT {
            return Err(FrameSkip::OutOfFixedRange);
        }
        for axis in 0..3 {
            rows[r][axis] = (m[(r, axis)] * scale).round() as i32;
        }
        rows[r][3] = (t[r] * scale).round() as i32;
    }
    let max_distance = (config.vnn_max_distance_mm * scale).round().min(FIXED_LIMIT) as u32;
    Ok(VnnParams {
        image_from_volume_u: rows[0],
        image_from_volume_v: rows[1],
        image_from_volume_w: rows[2],
        dims: [dims[0], dims[1], dims[2], 0],
        slab: [0, 0, 0, 0],
        box_min,
        box_size,
        image,
        mode: [max_distance, config.mask.reject_below(), 0, 0],
    })
}

/// Splits `nz` planes of `plane_voxels` voxels into slabs whose state buffer (4 bytes per voxel)
/// fits in `max_binding_bytes`, each at least `min_depth` planes deep (the hole-filling halo).
pub fn slab_bounds(
    plane_voxels: u64,
    nz: u32,
    max_binding_bytes: u64,
    min_depth: u32,
) -> Option<Vec<[u32; 2]>> {
    let plane_bytes = plane_voxels * 4;
    if plane_bytes == 0 {
        return None;
    }
    let depth = (max_binding_bytes / plane_bytes).min(u64::from(nz)) as u32;
    if depth == 0 || (depth < min_depth.min(nz)) {
        return None;
    }
    let mut slabs = Vec::new();
    let mut z = 0;
    while z < nz {
        let end = (z + depth).min(nz);
        slabs.push([z, end]);
        z = end;
    }
    // A last slab thinner than the halo borrows planes from its neighbour.
    if slabs.len() > 1 {
        let last = slabs.len() - 1;
        let thin = slabs[last][1] - slabs[last][0];
        if thin < min_depth {
            let need = min_depth - thin;
            slabs[last - 1][1] -= need;
            slabs[last][0] -= need;
            if slabs[last - 1][1] - slabs[last - 1][0] < min_depth {
                return None;
            }
        }
    }
    Some(slabs)
}
