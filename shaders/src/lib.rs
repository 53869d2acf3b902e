//! The WGSL sources of the compounding engine, one kernel per file, embedded at compile time.
//!
//! Each kernel `shaders/<name>.wgsl` has a CPU mirror `engine/src/cpu/<name>.rs` and a pipeline labelled
//! `"<name>"`; the two are written in the same shape so they can be compared line by line. The splat
//! kernels share `splat_common.wgsl` (structs, bindings 0..2, PLUS's fixed-point helpers), and the
//! kernels over a slab's voxel states share `fill_common.wgsl` (`FillParams`, binding 0): each is
//! prepended to its kernels here (WGSL has no includes).

/// Helpers shared by the splat kernels (mirror: `engine/src/cpu/splat_common.rs`).
pub const SPLAT_COMMON: &str = include_str!("../splat_common.wgsl");
/// `FillParams` and its binding, shared by the kernels over a slab's voxel states (mirror:
/// `engine/src/layout.rs`).
pub const FILL_COMMON: &str = include_str!("../fill_common.wgsl");

/// A kernel: its pipeline label and complete WGSL source.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Kernel {
    /// Pipeline label and file stem.
    pub name: &'static str,
    /// The kernel's own file.
    pub body: &'static str,
    /// The shared source that goes in front (`SPLAT_COMMON` or `FILL_COMMON`), if any.
    pub preamble: Option<&'static str>,
}

impl Kernel {
    /// The complete source handed to the shader compiler.
    pub fn source(&self) -> String {
        match self.preamble {
            Some(preamble) => format!("{preamble}\n{}", self.body),
            None => self.body.to_string(),
        }
    }
}

/// `compound_elect`: per pixel, bid for the voxels it reaches.
pub const COMPOUND_ELECT: Kernel = Kernel {
    name: "compound_elect",
    body: include_str!("../compound_elect.wgsl"),
    preamble: Some(SPLAT_COMMON),
};

/// `compound_splat`: per voxel leader, apply the frame's contributions in PLUS order.
pub const COMPOUND_SPLAT: Kernel = Kernel {
    name: "compound_splat",
    body: include_str!("../compound_splat.wgsl"),
    preamble: Some(SPLAT_COMMON),
};

/// `compound_sum`: per pixel, add to the order-free MEAN's integer sums.
pub const COMPOUND_SUM: Kernel = Kernel {
    name: "compound_sum",
    body: include_str!("../compound_sum.wgsl"),
    preamble: Some(SPLAT_COMMON),
};

/// `resolve_sums`: the order-free MEAN's states from its sums.
pub const RESOLVE_SUMS: Kernel = Kernel {
    name: "resolve_sums",
    body: include_str!("../resolve_sums.wgsl"),
    preamble: Some(FILL_COMMON),
};

/// `compound_vnn`: backward gather from the nearest frame plane.
pub const COMPOUND_VNN: Kernel = Kernel {
    name: "compound_vnn",
    body: include_str!("../compound_vnn.wgsl"),
    preamble: None,
};

/// `mark_bricks`: per voxel, mark the 8x8x8 bricks that hold a known voxel (for `fill_holes`).
pub const MARK_BRICKS: Kernel = Kernel {
    name: "mark_bricks",
    body: include_str!("../mark_bricks.wgsl"),
    preamble: Some(FILL_COMMON),
};

/// `fill_holes`: resolve states to grey values and apply PLUS hole filling.
pub const FILL_HOLES: Kernel = Kernel {
    name: "fill_holes",
    body: include_str!("../fill_holes.wgsl"),
    preamble: Some(FILL_COMMON),
};

/// `sort_count`: per run of `RUN_PIXELS` columns of a row, count each voxel's contributions and list the
/// touched voxels.
pub const SORT_COUNT: Kernel = Kernel {
    name: "sort_count",
    body: include_str!("../sort_count.wgsl"),
    preamble: Some(SPLAT_COMMON),
};

/// `sort_scan`: one workgroup, the touched voxels' first entries (a prefix sum of their counts).
pub const SORT_SCAN: Kernel = Kernel {
    name: "sort_scan",
    body: include_str!("../sort_scan.wgsl"),
    preamble: Some(SPLAT_COMMON),
};

/// `sort_scatter`: per run of `RUN_PIXELS` columns of a row, write each contribution into its voxel's
/// run.
pub const SORT_SCATTER: Kernel = Kernel {
    name: "sort_scatter",
    body: include_str!("../sort_scatter.wgsl"),
    preamble: Some(SPLAT_COMMON),
};

/// `sort_apply`: per touched voxel, sort its run into paste order and apply it.
pub const SORT_APPLY: Kernel = Kernel {
    name: "sort_apply",
    body: include_str!("../sort_apply.wgsl"),
    preamble: Some(SPLAT_COMMON),
};

/// `resolve_states`: voxel states to grey values when there is no hole filling.
pub const RESOLVE_STATES: Kernel = Kernel {
    name: "resolve_states",
    body: include_str!("../resolve_states.wgsl"),
    preamble: Some(FILL_COMMON),
};

/// Every kernel.
pub const ALL: [Kernel; 12] = [
    COMPOUND_ELECT,
    COMPOUND_SPLAT,
    SORT_COUNT,
    SORT_SCAN,
    SORT_SCATTER,
    SORT_APPLY,
    COMPOUND_SUM,
    RESOLVE_SUMS,
    COMPOUND_VNN,
    MARK_BRICKS,
    FILL_HOLES,
    RESOLVE_STATES,
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_shader_parses_and_validates_with_naga() {
        for kernel in ALL {
            let source = kernel.source();
            let module = naga::front::wgsl::parse_str(&source)
                .unwrap_or_else(|e| panic!("{}: {}", kernel.name, e.emit_to_string(&source)));
            let mut validator = naga::valid::Validator::new(
                naga::valid::ValidationFlags::all(),
                naga::valid::Capabilities::all(),
            );
            validator
                .validate(&module)
                .unwrap_or_else(|e| panic!("{}: {}", kernel.name, e.emit_to_string(&source)));
            assert_eq!(
                module.entry_points.len(),
                1,
                "{}: one kernel per file",
                kernel.name
            );
            assert_eq!(module.entry_points[0].name, "main");
        }
    }
}
