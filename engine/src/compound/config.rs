//! What a compounding run does: method, compounding rule, masks, hole filling, backend.
//!
//! The vocabulary is PLUS's (`vtkIGSIOVolumeReconstructor`): a PLUS `VolumeReconstruction` element maps
//! one to one onto a [`CompoundConfig`] (see `CompoundConfig::from_plus`), and the defaults are PLUS's.

/// How a pixel reaches the voxels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Method {
    /// Forward splat into the nearest voxel (PLUS `NEAREST_NEIGHBOR`, "PNN").
    Nearest,
    /// Forward splat into the 8 surrounding voxels with trilinear weights (PLUS `LINEAR`).
    Linear,
    /// Backward (gather): every voxel takes the pixel under its projection onto the nearest frame
    /// plane within [`CompoundConfig::vnn_max_distance_mm`] (voxel nearest neighbour, as CustusX's VNN and
    /// ImFusion's "GPU Backward"). Leaves no holes for sparse sweeps.
    VoxelNearest,
}

impl Method {
    /// Parses `pnn`, `linear`, `vnn` (the CLI names).
    pub fn parse(name: &str) -> Option<Self> {
        match name.to_ascii_lowercase().as_str() {
            "pnn" | "nearest" | "nearest_neighbor" => Some(Self::Nearest),
            "linear" => Some(Self::Linear),
            "vnn" => Some(Self::VoxelNearest),
            _ => None,
        }
    }

    /// The CLI name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Nearest => "pnn",
            Self::Linear => "linear",
            Self::VoxelNearest => "vnn",
        }
    }
}

/// How overlapping contributions combine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Compounding {
    /// PLUS `MEAN`: a running weighted mean with PLUS's per-step integer rounding.
    Mean,
    /// PLUS `MAXIMUM`.
    Maximum,
    /// PLUS `LATEST`: the last contribution (in frame order, then pixel scan order) wins.
    Latest,
}

impl Compounding {
    /// Parses `mean`, `max`/`maximum`, `latest`.
    pub fn parse(name: &str) -> Option<Self> {
        match name.to_ascii_lowercase().as_str() {
            "mean" => Some(Self::Mean),
            "max" | "maximum" => Some(Self::Maximum),
            "latest" => Some(Self::Latest),
            _ => None,
        }
    }

    /// The CLI name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Mean => "mean",
            Self::Maximum => "max",
            Self::Latest => "latest",
        }
    }

    pub(crate) fn code(self) -> u32 {
        match self {
            Self::Mean => 0,
            Self::Maximum => 1,
            Self::Latest => 2,
        }
    }
}

/// How MEAN combines the contributions a voxel receives (forward methods; MAXIMUM and LATEST are
/// PLUS's in both: a maximum does not depend on the order, and LATEST is the order itself).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Accumulation {
    /// PLUS's running mean, rounded to an integer at every step: its result depends on the order of a
    /// voxel's contributions, which the engine keeps, so the volume is PLUS's byte for byte.
    #[default]
    Plus,
    /// The true weighted mean: per voxel, integer sums of the weights and of weight x value (weights in
    /// PLUS's accumulation units, 256 per full contribution), added with atomics in any order and
    /// divided once, rounded, when the volume is read. Integer addition commutes, so every run and
    /// every backend gives the same bytes without ordering anything. A voxel holds up to 65 793 full
    /// contributions (2^32 / (255 x 256)) before its sum could wrap; then it reads 255.
    OrderFree,
}

impl Accumulation {
    /// Parses `plus`, `order-free` (or `order_free`).
    pub fn parse(name: &str) -> Option<Self> {
        match name.to_ascii_lowercase().as_str() {
            "plus" => Some(Self::Plus),
            "order-free" | "order_free" | "orderfree" => Some(Self::OrderFree),
            _ => None,
        }
    }

    /// The CLI name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Plus => "plus",
            Self::OrderFree => "order-free",
        }
    }
}

/// How MEAN accumulates when nothing asks otherwise (no PLUS config, no flag): the order-free mean,
/// which is closer to the truth than PLUS's per-step rounding (measured on an analytic phantom by
/// `engine/tests/compound_backends.rs`, figures in BENCHMARKS.md) and needs no per-voxel ordering. A PLUS
/// config always gets [`Accumulation::Plus`].
pub const DEFAULT_ACCUMULATION: Accumulation = Accumulation::OrderFree;

/// PLUS's `Optimization` switch. All three use the engine's exact fixed-point arithmetic (PLUS's `FULL`
/// numerics); the switch selects what differs in *semantics*: `None` tests the fan per pixel (PLUS's
/// unoptimised path, no 1-pixel margin) and counts nearest-neighbour MAXIMUM/LATEST hits in the
/// accumulation buffer; `Full` and `Partial` clip each image row to an interval (PLUS's optimised path).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum PlusOptimization {
    /// `FULL` (PLUS default).
    #[default]
    Full,
    /// `PARTIAL`.
    Partial,
    /// `NONE`.
    None,
}

/// The fan mask of a curvilinear probe, in pixels of the MF image (PLUS `FanOriginPixel`,
/// `FanAnglesDeg`, `FanRadiusStartPixel`, `FanRadiusStopPixel`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FanMask {
    /// Left and right edge angles, degrees (0 = straight down; PLUS swaps them when given reversed).
    pub angles_deg: [f64; 2],
    /// Fan apex, pixels (column, row).
    pub origin_px: [f64; 2],
    /// Inner radius, pixels.
    pub radius_start_px: f64,
    /// Outer radius, pixels (PLUS default 500).
    pub radius_stop_px: f64,
}

/// Which pixels of a frame are used.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PixelMask {
    /// PLUS `ClipRectangleOrigin` and `ClipRectangleSize` (pixels); `None` (or a zero size) = whole image.
    pub clip_rectangle: Option<([i32; 2], [i32; 2])>,
    /// PLUS fan; `None` (or both angles 0) = no fan.
    pub fan: Option<FanMask>,
    /// PLUS `PixelRejectionThreshold`: pixels darker than this are not used.
    pub pixel_rejection_threshold: Option<f64>,
}

impl PixelMask {
    /// The clip rectangle PLUS applies, or `None` for the whole image.
    pub fn effective_clip(&self) -> Option<([i32; 2], [i32; 2])> {
        self.clip_rectangle.filter(|(_, size)| size[0] > 0 && size[1] > 0)
    }

    /// The fan PLUS applies (it ignores a fan whose angles are both 0).
    pub fn effective_fan(&self) -> Option<FanMask> {
        self.fan
            .filter(|f| f.angles_deg[0] != 0.0 || f.angles_deg[1] != 0.0)
    }

    /// Pixels with a value below this are rejected (0 = none rejected): PLUS rejects `v < threshold`,
    /// which for integer `v` is `v < ceil(threshold)`.
    pub fn reject_below(&self) -> u32 {
        match self.pixel_rejection_threshold {
            Some(t) if t.is_finite() => t.ceil().clamp(0.0, 256.0) as u32,
            Some(t) if t == f64::INFINITY => 256,
            _ => 0,
        }
    }
}

/// One hole-filling kernel (PLUS `HoleFillingElement`), tried in order on every voxel that no pixel
/// reached; the first that succeeds fills the voxel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HoleFillingElement {
    /// Look along 13 directions for a filled voxel on both sides and interpolate along the shortest
    /// stick(s).
    Stick {
        /// `StickLengthLimit`: the longest stick, voxels.
        length_limit: u32,
        /// `NumberOfSticksToUse`.
        sticks_to_use: u32,
    },
    /// Mean of the filled voxels in the smallest cube (3, 5, .. up to `size`) that has any.
    NearestNeighbor {
        /// `Size` (odd), voxels.
        size: u32,
        /// `MinimumKnownVoxelsRatio`.
        min_known_ratio: f32,
    },
    /// Gaussian-weighted mean over a `size`^3 cube.
    Gaussian {
        /// `Size` (odd), voxels.
        size: u32,
        /// `Stdev`, voxels.
        stdev: f32,
        /// `MinimumKnownVoxelsRatio`.
        min_known_ratio: f32,
    },
    /// As `Gaussian`, each weight multiplied by the voxel's accumulation value.
    GaussianAccumulation {
        /// `Size` (odd), voxels.
        size: u32,
        /// `Stdev`, voxels.
        stdev: f32,
        /// `MinimumKnownVoxelsRatio`.
        min_known_ratio: f32,
    },
    /// Inverse-distance-weighted mean over a `size`^3 cube.
    DistanceWeightInverse {
        /// `Size` (odd), voxels.
        size: u32,
        /// `MinimumKnownVoxelsRatio`.
        min_known_ratio: f32,
    },
}

impl HoleFillingElement {
    /// How far (voxels) this kernel looks from the hole.
    pub fn reach_voxels(&self) -> u32 {
        match *self {
            Self::Stick { length_limit, .. } => length_limit.saturating_sub(1),
            Self::NearestNeighbor { size, .. }
            | Self::Gaussian { size, .. }
            | Self::GaussianAccumulation { size, .. }
            | Self::DistanceWeightInverse { size, .. } => size.saturating_sub(1) / 2,
        }
    }
}

/// Which compute backend runs the kernels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum BackendChoice {
    /// A hardware GPU adapter if there is one, else the CPU backend (never a software Vulkan adapter such
    /// as lavapipe: it runs the kernels slower than the CPU backend on the same cores).
    #[default]
    Auto,
    /// A wgpu adapter (hardware, else the fallback adapter); an error when there is none.
    Gpu,
    /// The rayon CPU reference backend.
    Cpu,
}

impl BackendChoice {
    /// Parses `auto`, `gpu`, `cpu`.
    pub fn parse(name: &str) -> Option<Self> {
        match name.to_ascii_lowercase().as_str() {
            "auto" => Some(Self::Auto),
            "gpu" => Some(Self::Gpu),
            "cpu" => Some(Self::Cpu),
            _ => None,
        }
    }

    /// The CLI name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::Gpu => "gpu",
            Self::Cpu => "cpu",
        }
    }
}

/// Settings files spell these choices as the command line does: serde writes the CLI name and reads with
/// the same parser, so every spelling the command line takes works in a file too.
macro_rules! serde_by_cli_name {
    ($($choice:ty: $expected:literal),* $(,)?) => {$(
        impl serde::Serialize for $choice {
            fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
                serializer.serialize_str(self.name())
            }
        }

        impl<'de> serde::Deserialize<'de> for $choice {
            fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
                let name = String::deserialize(deserializer)?;
                Self::parse(&name).ok_or_else(|| {
                    serde::de::Error::custom(format!("{name:?} is not {}", $expected))
                })
            }
        }
    )*};
}

serde_by_cli_name!(
    Method: "pnn, linear or vnn",
    Compounding: "mean, max or latest",
    Accumulation: "order-free or plus",
    BackendChoice: "auto, gpu or cpu",
);

/// Everything that decides the compounded voxels (geometry aside).
#[derive(Debug, Clone, PartialEq)]
pub struct CompoundConfig {
    /// Splat nearest, splat trilinear, or gather.
    pub method: Method,
    /// How overlapping contributions combine (forward methods; [`Method::VoxelNearest`] takes the
    /// nearest frame and accepts only [`Compounding::Mean`], the default).
    pub compounding: Compounding,
    /// Clip rectangle, fan, pixel rejection.
    pub mask: PixelMask,
    /// PLUS's `Optimization` (see [`PlusOptimization`]).
    pub optimization: PlusOptimization,
    /// Hole filling applied to snapshots, in order; empty = none.
    pub hole_filling: Vec<HoleFillingElement>,
    /// Use every `skip_interval`-th frame of a batch (PLUS `SkipInterval`, at least 1).
    pub skip_interval: u32,
    /// [`Method::VoxelNearest`]: the farthest a frame plane may be from a voxel centre, mm.
    pub vnn_max_distance_mm: f64,
    /// How MEAN accumulates (see [`Accumulation`]).
    pub accumulation: Accumulation,
}

impl Default for CompoundConfig {
    fn default() -> Self {
        Self {
            method: Method::Nearest,
            compounding: Compounding::Mean,
            mask: PixelMask::default(),
            optimization: PlusOptimization::Full,
            hole_filling: Vec::new(),
            skip_interval: 1,
            vnn_max_distance_mm: 2.0,
            accumulation: DEFAULT_ACCUMULATION,
        }
    }
}

/// Why a configuration cannot run.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConfigError {
    /// A parameter is outside what the kernels support.
    #[error("invalid compounding parameter {name}: {problem}")]
    Invalid {
        /// The parameter (PLUS name where there is one).
        name: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// A PLUS feature the engine does not implement.
    #[error("unsupported PLUS configuration: {0}")]
    Unsupported(String),
}

impl CompoundConfig {
    /// Checks every parameter; the kernels rely on these bounds.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |name, problem: String| Err(ConfigError::Invalid { name, problem });
        if self.skip_interval == 0 {
            return invalid("SkipInterval", "must be at least 1".into());
        }
        if self.method == Method::VoxelNearest && self.compounding != Compounding::Mean {
            return invalid(
                "CompoundingMode",
                format!(
                    "the vnn method takes the nearest frame; compounding {} does not apply (leave it at mean)",
                    self.compounding.name()
                ),
            );
        }
        if !(self.vnn_max_distance_mm.is_finite() && self.vnn_max_distance_mm > 0.0) {
            return invalid(
                "vnn_max_distance_mm",
                format!("must be finite and > 0, got {}", self.vnn_max_distance_mm),
            );
        }
        if let Some(fan) = self.mask.fan {
            let finite = fan
                .angles_deg
                .iter()
                .chain(fan.origin_px.iter())
                .all(|v| v.is_finite())
                && fan.radius_start_px.is_finite()
                && fan.radius_stop_px.is_finite();
            if !finite {
                return invalid("FanAnglesDeg/FanOriginPixel/FanRadius*", "must be finite".into());
            }
            if fan.angles_deg.iter().any(|a| a.abs() >= 90.0) {
                return invalid(
                    "FanAnglesDeg",
                    format!(
                        "angles must be within (-90, 90) degrees, got {:?}",
                        fan.angles_deg
                    ),
                );
            }
        }
        if let Some(t) = self.mask.pixel_rejection_threshold
            && t.is_nan()
        {
            return invalid("PixelRejectionThreshold", "is NaN".into());
        }
        for (i, e) in self.hole_filling.iter().enumerate() {
            match *e {
                HoleFillingElement::Stick {
                    length_limit,
                    sticks_to_use,
                } => {
                    if !(2..=64).contains(&length_limit) {
                        return invalid(
                            "StickLengthLimit",
                            format!("element {i}: must be 2..=64, got {length_limit}"),
                        );
                    }
                    if !(1..=13).contains(&sticks_to_use) {
                        return invalid(
                            "NumberOfSticksToUse",
                            format!("element {i}: must be 1..=13, got {sticks_to_use}"),
                        );
                    }
                }
                HoleFillingElement::NearestNeighbor {
                    size,
                    min_known_ratio,
                }
                | HoleFillingElement::DistanceWeightInverse {
                    size,
                    min_known_ratio,
                } => {
                    check_kernel(i, size, min_known_ratio)?;
                }
                HoleFillingElement::Gaussian {
                    size,
                    stdev,
                    min_known_ratio,
                }
                | HoleFillingElement::GaussianAccumulation {
                    size,
                    stdev,
                    min_known_ratio,
                } => {
                    check_kernel(i, size, min_known_ratio)?;
                    if !(stdev.is_finite() && stdev > 0.0) {
                        return invalid(
                            "Stdev",
                            format!("element {i}: must be finite and > 0, got {stdev}"),
                        );
                    }
                }
            }
        }
        Ok(())
    }

    /// Whether frames are compounded by the order-free sums (forward MEAN with
    /// [`Accumulation::OrderFree`]) rather than PLUS's ordered paste.
    pub fn uses_sums(&self) -> bool {
        self.accumulation == Accumulation::OrderFree
            && self.compounding == Compounding::Mean
            && self.method != Method::VoxelNearest
    }

    /// The farthest any hole-filling kernel looks, voxels (the halo a slab needs).
    pub fn hole_filling_reach(&self) -> u32 {
        self.hole_filling
            .iter()
            .map(HoleFillingElement::reach_voxels)
            .max()
            .unwrap_or(0)
    }
}

fn check_kernel(i: usize, size: u32, ratio: f32) -> Result<(), ConfigError> {
    if size.is_multiple_of(2) || !(1..=15).contains(&size) {
        return Err(ConfigError::Invalid {
            name: "Size",
            problem: format!("element {i}: must be odd and 1..=15, got {size}"),
        });
    }
    if !ratio.is_finite() {
        return Err(ConfigError::Invalid {
            name: "MinimumKnownVoxelsRatio",
            problem: format!("element {i}: must be finite, got {ratio}"),
        });
    }
    Ok(())
}
