//! The structs shared by the WGSL kernels and their CPU mirrors, byte for byte (`#[repr(C)]`, Pod).
//!
//! Every field is a `vec4` of 32-bit integers so that WGSL's uniform layout rules (16-byte alignment)
//! and Rust's agree without padding tricks; `tests::layouts_match_wgsl` checks sizes and offsets
//! against naga's reflection of the shaders.
//!
//! Fixed point: positions in voxel units carry [`FIXED_ONE`] = 2^14 per voxel (PLUS's `fixed` type);
//! the gather kernel's image coordinates carry [`VNN_ONE`] = 2^12 per pixel / per mm.

use bytemuck::{Pod, Zeroable};

/// One voxel in the splat kernels' fixed point (PLUS's `fixed`: 14 fractional bits).
pub const FIXED_ONE: i32 = 1 << 14;
/// Fractional bits of the gather (VNN) kernel's image coordinates and distances.
pub const VNN_ONE: i32 = 1 << 12;
/// "No leader yet" in the election buffer. Bids are stored inverted (`!pixel_id`) and elected with an
/// atomic max, so a zeroed buffer means "nobody" and needs no fill pass.
pub const NO_LEADER: u32 = 0;
/// "No frame yet" in the VNN distance buffer (distances are stored inverted too: nearer = larger).
pub const NO_DISTANCE: u32 = 0;

/// Parameters of one splat dispatch (one frame into one slab): `compound_elect` and `compound_splat`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Pod, Zeroable)]
pub struct SplatParams {
    /// Volume-index change per image column, fixed point (x, y, z, 0).
    pub volume_from_image_x: [i32; 4],
    /// Volume-index change per image row, fixed point.
    pub volume_from_image_y: [i32; 4],
    /// Volume index of pixel (0, 0), fixed point.
    pub volume_from_image_t: [i32; 4],
    /// Volume dimensions (nx, ny, nz, 0).
    pub dims: [u32; 4],
    /// This slab: first z, one past the last z, 0, 0.
    pub slab: [u32; 4],
    /// Image width, height, first word of the frame in the pool buffer, first row in the row table.
    pub image: [u32; 4],
    /// Gather window: columns either side, rows below, 0, 0.
    pub window: [u32; 4],
    /// Interpolation (0 nearest, 1 linear), compounding (0 mean, 1 max, 2 latest), reject-below value,
    /// flags (bit 0: nearest MAX/LATEST add 256 per hit to the accumulator, PLUS's unoptimised path;
    /// bit 1: `compound_sum` subtracts the frame's contributions instead of adding them).
    pub mode: [u32; 4],
}

/// `SplatParams::mode[3]` bit: `compound_sum` takes the frame out of the sums (a re-registered segment's
/// frames leave with their old pose and come back with the new one).
pub const SUBTRACT_FLAG: u32 = 2;

/// Parameters of one VNN gather dispatch (one frame over a box of voxels of one slab): `compound_vnn`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Pod, Zeroable)]
pub struct VnnParams {
    /// Image column of voxel index (i, j, k): dot with (i, j, k, 1), [`VNN_ONE`] per pixel.
    pub image_from_volume_u: [i32; 4],
    /// Image row, [`VNN_ONE`] per pixel.
    pub image_from_volume_v: [i32; 4],
    /// Signed distance to the frame plane, [`VNN_ONE`] per mm.
    pub image_from_volume_w: [i32; 4],
    /// Volume dimensions (nx, ny, nz, 0).
    pub dims: [u32; 4],
    /// This slab: first z, one past the last z, 0, 0.
    pub slab: [u32; 4],
    /// First voxel of the box this dispatch covers (i, j, k, 0).
    pub box_min: [u32; 4],
    /// Size of the box (voxels along i, j, k, 0).
    pub box_size: [u32; 4],
    /// Image width, height, first word of the frame in the pool buffer, first row in the row table.
    pub image: [u32; 4],
    /// Largest accepted |distance| ([`VNN_ONE`] per mm), reject-below value, 0, 0.
    pub mode: [u32; 4],
}

/// Parameters of one hole-filling / resolve dispatch over one slab: `fill_holes`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Pod, Zeroable)]
pub struct FillParams {
    /// Volume dimensions (nx, ny, nz, 0).
    pub dims: [u32; 4],
    /// This slab's first z and end z, the previous slab's first z, the next slab's end z.
    pub slab: [u32; 4],
    /// Number of hole-filling elements, output words in this slab, the elements' largest reach in voxels
    /// (holes with nothing known that near stay 0 without a search), 0.
    pub counts: [u32; 4],
}

/// One hole-filling element as the kernel reads it (`vec4<u32>` in `elements`):
/// `kind` (0 stick, 1 nearest, 2 gaussian, 3 gaussian-accumulation, 4 inverse distance),
/// `a` (stick length limit, or cube size), `b` (sticks to use, or minimum known voxels), `c` (offset of
/// the kernel weights in `weights`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Pod, Zeroable)]
pub struct FillElement {
    /// Kernel kind.
    pub kind: u32,
    /// Stick length limit, or cube size.
    pub a: u32,
    /// Sticks to use, or the minimum number of known voxels.
    pub b: u32,
    /// First weight of this element in the weight table.
    pub c: u32,
}

/// Hole-filling element kinds.
pub mod fill_kind {
    /// STICK.
    pub const STICK: u32 = 0;
    /// `NEAREST_NEIGHBOR`.
    pub const NEAREST: u32 = 1;
    /// GAUSSIAN.
    pub const GAUSSIAN: u32 = 2;
    /// `GAUSSIAN_ACCUMULATION`.
    pub const GAUSSIAN_ACCUMULATION: u32 = 3;
    /// `DISTANCE_WEIGHT_INVERSE`.
    pub const DISTANCE_WEIGHT_INVERSE: u32 = 4;
}

/// The 13 stick directions of PLUS's STICK kernel, in PLUS's order.
pub const STICKS: [[i32; 3]; 13] = [
    [1, 0, 0],
    [0, 1, 0],
    [0, 0, 1],
    [1, 1, 0],
    [1, 0, 1],
    [0, 1, 1],
    [1, -1, 0],
    [1, 0, -1],
    [0, 1, -1],
    [1, 1, 1],
    [-1, 1, 1],
    [1, -1, 1],
    [-1, -1, 1],
];

/// Weights of stick results (`1 / (length * |direction|)`), fixed point, so that both backends average
/// sticks with the same integers.
pub const STICK_WEIGHT_ONE: f64 = (1u32 << 20) as f64;

/// Packs a voxel's state: grey value in bits 16..24, PLUS's accumulation value in bits 0..16.
pub const fn pack_state(value: u32, acc: u32) -> u32 {
    (value << 16) | acc
}

/// The grey value of a packed state.
pub const fn state_value(state: u32) -> u32 {
    (state >> 16) & 0xFF
}

/// The accumulation value of a packed state.
pub const fn state_acc(state: u32) -> u32 {
    state & 0xFFFF
}
