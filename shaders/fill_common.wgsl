// fill_common: the parameters and binding 0 shared by the kernels over a slab's voxel states
// (resolve_sums, mark_bricks, fill_holes, resolve_states), prepended to each (WGSL has no includes).
// Mirror: FillParams in engine/src/layout.rs.

struct FillParams {
    dims: vec4<u32>,
    slab: vec4<u32>,
    counts: vec4<u32>,
}

@group(0) @binding(0) var<uniform> params: FillParams;
