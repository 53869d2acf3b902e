//! The `VolumeReconstruction` element, read as `vtkIGSIOVolumeReconstructor::ReadConfiguration` reads
//! it: its enumerations, the deprecated attributes and the compounding-mode fallback, with everything
//! PLUS would only warn about kept in `warnings`.

use std::path::Path;

use super::attributes::{Attrs, Notes};
use super::bad_value;
use super::hole_filling::{PlusHoleFillingElement, read_hole_filling};
use super::xml::XmlElement;
use crate::io::error::IoError;
use crate::io::text::eq_ignore_case;

/// `Interpolation`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interpolation {
    /// `NEAREST_NEIGHBOR` (PLUS default).
    NearestNeighbor,
    /// `LINEAR`.
    Linear,
}

/// `Optimization`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Optimization {
    /// `FULL` (PLUS default).
    Full,
    /// `PARTIAL`.
    Partial,
    /// `NONE`.
    None,
    /// `OPENCL` (GPU acceleration in PLUS).
    OpenCl,
}

/// `CompoundingMode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CompoundingMode {
    /// `LATEST`: the last frame wins.
    Latest,
    /// `MEAN`.
    Mean,
    /// `IMPORTANCE_MASK`: weighted by a per-pixel mask image.
    ImportanceMask,
    /// `MAXIMUM`.
    Maximum,
}

/// How [`PlusReconstructionConfig::compounding_mode`] was decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CompoundingModeSource {
    /// A recognised `CompoundingMode` attribute.
    Explicit,
    /// No usable `CompoundingMode`; deprecated `Calculation="MAXIMUM"` gave MAXIMUM.
    DeprecatedCalculation,
    /// No usable `CompoundingMode`; deprecated `Compounding="OFF"` gave LATEST.
    DeprecatedCompoundingOff,
    /// No usable `CompoundingMode`: PLUS falls back to MEAN (with a warning).
    Fallback,
}

/// An enumerated value PLUS does not recognise (it warns and keeps its default).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnrecognizedValue {
    /// Element and attribute, e.g. `VolumeReconstruction/Interpolation`.
    pub attribute: String,
    /// The value in the file.
    pub value: String,
    /// What PLUS uses instead.
    pub plus_uses: String,
}

/// The `VolumeReconstruction` element, mirroring `vtkIGSIOVolumeReconstructor::ReadConfiguration`.
#[derive(Debug, Clone, PartialEq)]
pub struct PlusReconstructionConfig {
    /// `ReferenceCoordinateFrame` (default `Reference`).
    pub reference_coordinate_frame: String,
    /// `ImageCoordinateFrame` (default `Image`).
    pub image_coordinate_frame: String,
    /// `OutputSpacing`, mm (PLUS requires it; `None` with a warning when missing).
    pub output_spacing_mm: Option<[f64; 3]>,
    /// `OutputOrigin`, mm.
    pub output_origin_mm: Option<[f64; 3]>,
    /// `OutputExtent` (imin imax jmin jmax kmin kmax, voxels).
    pub output_extent: Option<[i32; 6]>,
    /// `ClipRectangleOrigin`, pixels.
    pub clip_rectangle_origin: Option<[i32; 2]>,
    /// `ClipRectangleSize`, pixels (PLUS clips only when both are > 0).
    pub clip_rectangle_size: Option<[i32; 2]>,
    /// `FanAnglesDeg` (or the deprecated `FanAngles` when that is all there is), degrees; PLUS
    /// applies a fan mask only when one of them is non-zero.
    pub fan_angles_deg: Option<[f64; 2]>,
    /// `FanOriginPixel` (or deprecated `FanOrigin`).
    pub fan_origin_pixel: Option<[f64; 2]>,
    /// `FanRadiusStartPixel` (PLUS default 0).
    pub fan_radius_start_pixel: Option<f64>,
    /// `FanRadiusStopPixel` (or deprecated `FanDepth`; PLUS default 500).
    pub fan_radius_stop_pixel: Option<f64>,
    /// `EnableFanAnglesAutoDetect` (default false).
    pub enable_fan_angles_auto_detect: bool,
    /// `FanAnglesAutoDetectBrightnessThreshold`.
    pub fan_angles_auto_detect_brightness_threshold: Option<f64>,
    /// `FanAnglesAutoDetectFilterRadiusPixel`.
    pub fan_angles_auto_detect_filter_radius_pixel: Option<i32>,
    /// `Interpolation` (default `NEAREST_NEIGHBOR`).
    pub interpolation: Interpolation,
    /// `Optimization` (default FULL).
    pub optimization: Optimization,
    /// `CompoundingMode`, after PLUS's fallback rule.
    pub compounding_mode: CompoundingMode,
    /// How `compounding_mode` was decided.
    pub compounding_mode_source: CompoundingModeSource,
    /// `NumberOfThreads`.
    pub number_of_threads: Option<i32>,
    /// `FillHoles` (`ON`/`OFF`, default OFF).
    pub fill_holes: bool,
    /// `HoleFilling/HoleFillingElement`s, in order (read only when `fill_holes`, as PLUS does).
    pub hole_filling: Vec<PlusHoleFillingElement>,
    /// `PixelRejectionThreshold` (rejection disabled when absent).
    pub pixel_rejection_threshold: Option<f64>,
    /// `SkipInterval` (at least 1: PLUS resets smaller values to 1 with a warning).
    pub skip_interval: u32,
    /// `ImportanceMaskFilename` (required by PLUS for `IMPORTANCE_MASK`), as written.
    pub importance_mask_filename: Option<String>,
    /// `RecomputeOutputSpacing` (default false).
    pub recompute_output_spacing: bool,
    /// Enumerated values PLUS would not recognise.
    pub unrecognized: Vec<UnrecognizedValue>,
    /// Attributes of `VolumeReconstruction` that PLUS does not read.
    pub unknown_attributes: Vec<(String, String)>,
    /// What PLUS would warn about.
    pub warnings: Vec<String>,
}

/// Attributes of `VolumeReconstruction` that IGSIO reads.
const KNOWN_ATTRIBUTES: &[&str] = &[
    "ReferenceCoordinateFrame",
    "ImageCoordinateFrame",
    "OutputSpacing",
    "OutputOrigin",
    "OutputExtent",
    "ClipRectangleOrigin",
    "ClipRectangleSize",
    "FanAngles",
    "FanAnglesDeg",
    "FanOrigin",
    "FanOriginPixel",
    "FanDepth",
    "FanRadiusStartPixel",
    "FanRadiusStopPixel",
    "FanAnglesAutoDetectBrightnessThreshold",
    "FanAnglesAutoDetectFilterRadiusPixel",
    "PixelRejectionThreshold",
    "SkipInterval",
    "Interpolation",
    "Optimization",
    "CompoundingMode",
    "NumberOfThreads",
    "FillHoles",
    "EnableFanAnglesAutoDetect",
    "RecomputeOutputSpacing",
    "Compounding",
    "Calculation",
    "ImportanceMaskFilename",
];

pub(super) fn read_reconstruction(e: &XmlElement, path: &Path) -> Result<PlusReconstructionConfig, IoError> {
    let a = Attrs { element: e, path };
    let mut warnings = Vec::new();
    let mut unrecognized = Vec::new();
    let mut notes = Notes {
        warnings: &mut warnings,
        unrecognized: &mut unrecognized,
    };
    let interpolation = notes
        .enumerated(
            e,
            "Interpolation",
            &[
                ("LINEAR", Interpolation::Linear),
                ("NEAREST_NEIGHBOR", Interpolation::NearestNeighbor),
            ],
            "NEAREST_NEIGHBOR",
        )
        .unwrap_or(Interpolation::NearestNeighbor);
    let optimization = notes
        .enumerated(
            e,
            "Optimization",
            &[
                ("OPENCL", Optimization::OpenCl),
                ("FULL", Optimization::Full),
                ("PARTIAL", Optimization::Partial),
                ("NONE", Optimization::None),
            ],
            "FULL",
        )
        .unwrap_or(Optimization::Full);
    let explicit_mode = notes.enumerated(
        e,
        "CompoundingMode",
        &[
            ("LATEST", CompoundingMode::Latest),
            ("MEAN", CompoundingMode::Mean),
            ("IMPORTANCE_MASK", CompoundingMode::ImportanceMask),
            ("MAXIMUM", CompoundingMode::Maximum),
        ],
        "the fallback rule",
    );
    let fill_holes = notes.enumerated(e, "FillHoles", &[("ON", true), ("OFF", false)], "OFF") == Some(true);
    let compounding_deprecated =
        notes.enumerated(e, "Compounding", &[("ON", true), ("OFF", false)], "not set");
    let calculation_maximum = notes.enumerated(
        e,
        "Calculation",
        &[("WEIGHTED_AVERAGE", false), ("MAXIMUM", true)],
        "not set",
    );
    let mut bool_attr = |name: &str| -> bool {
        match e.attribute(name) {
            None => false,
            Some(v) if eq_ignore_case(v, "TRUE") => true,
            Some(v) if eq_ignore_case(v, "FALSE") => false,
            Some(v) => {
                warnings.push(format!("{name}=\"{v}\" is not TRUE or FALSE: PLUS keeps FALSE"));
                false
            }
        }
    };
    let enable_fan_angles_auto_detect = bool_attr("EnableFanAnglesAutoDetect");
    let recompute_output_spacing = bool_attr("RecomputeOutputSpacing");

    for deprecated in ["Compounding", "Calculation"] {
        if e.attribute(deprecated).is_some() {
            warnings.push(format!("{deprecated} is deprecated: use CompoundingMode instead"));
        }
    }
    let (compounding_mode, compounding_mode_source) = if let Some(mode) = explicit_mode {
        (mode, CompoundingModeSource::Explicit)
    } else {
        let resolved = if calculation_maximum == Some(true) {
            (
                CompoundingMode::Maximum,
                CompoundingModeSource::DeprecatedCalculation,
            )
        } else if compounding_deprecated == Some(false) {
            (
                CompoundingMode::Latest,
                CompoundingModeSource::DeprecatedCompoundingOff,
            )
        } else {
            (CompoundingMode::Mean, CompoundingModeSource::Fallback)
        };
        warnings.push(format!(
            "CompoundingMode has not been set: {:?} is assumed (PLUS's rule)",
            resolved.0
        ));
        resolved
    };

    let output_spacing_mm = a.floats::<3>("OutputSpacing")?;
    if output_spacing_mm.is_none() {
        warnings.push("OutputSpacing is missing (PLUS requires it)".to_string());
    }
    if let Some(s) = output_spacing_mm
        && s.iter().any(|v| *v <= 0.0)
    {
        return Err(bad_value(
            path,
            "VolumeReconstruction",
            "OutputSpacing",
            e.attribute("OutputSpacing").unwrap_or(""),
            "spacing must be positive",
        ));
    }
    let fan_angles_deg = match (a.floats::<2>("FanAnglesDeg")?, a.floats::<2>("FanAngles")?) {
        (Some(v), deprecated) => {
            if deprecated.is_some() {
                warnings.push("FanAngles is deprecated and ignored next to FanAnglesDeg".to_string());
            }
            Some(v)
        }
        (None, Some(v)) => {
            warnings.push(
                "FanAngles is deprecated: use FanAnglesDeg (current IGSIO overwrites FanAngles with FanAnglesDeg's default 0 0 on every frame; it is used here as FanAnglesDeg)"
                    .to_string(),
            );
            Some(v)
        }
        (None, None) => None,
    };
    let fan_origin_pixel = match (a.floats::<2>("FanOriginPixel")?, a.floats::<2>("FanOrigin")?) {
        (Some(v), _) => Some(v),
        (None, Some(v)) => {
            warnings.push("FanOrigin is deprecated: use FanOriginPixel (same value)".to_string());
            Some(v)
        }
        (None, None) => None,
    };
    let fan_radius_stop_pixel = match (a.float("FanRadiusStopPixel")?, a.float("FanDepth")?) {
        (Some(v), _) => Some(v),
        (None, Some(v)) => {
            warnings.push("FanDepth is deprecated: use FanRadiusStopPixel (same value)".to_string());
            Some(v)
        }
        (None, None) => None,
    };
    let skip_interval = match a.int("SkipInterval")? {
        Some(s) if s >= 1 => s as u32,
        Some(s) => {
            warnings.push(format!(
                "SkipInterval = {s} must be at least 1: reset to 1 (as PLUS does)"
            ));
            1
        }
        None => 1,
    };
    let importance_mask_filename = e.attribute("ImportanceMaskFilename").map(str::to_string);
    if compounding_mode == CompoundingMode::ImportanceMask && importance_mask_filename.is_none() {
        return Err(bad_value(
            path,
            "VolumeReconstruction",
            "ImportanceMaskFilename",
            "",
            "missing: CompoundingMode IMPORTANCE_MASK needs an importance mask image",
        ));
    }
    let hole_filling = if fill_holes {
        let Some(hf) = e.children.iter().find(|c| c.name == "HoleFilling") else {
            return Err(bad_value(
                path,
                "VolumeReconstruction",
                "FillHoles",
                e.attribute("FillHoles").unwrap_or("ON"),
                "FillHoles is ON but there is no nested HoleFilling element",
            ));
        };
        read_hole_filling(hf, path, &mut warnings, &mut unrecognized)?
    } else {
        Vec::new()
    };
    let unknown_attributes = e
        .attributes
        .iter()
        .filter(|(k, _)| !KNOWN_ATTRIBUTES.contains(&k.as_str()))
        .cloned()
        .collect();
    Ok(PlusReconstructionConfig {
        reference_coordinate_frame: e
            .attribute("ReferenceCoordinateFrame")
            .unwrap_or("Reference")
            .to_string(),
        image_coordinate_frame: e.attribute("ImageCoordinateFrame").unwrap_or("Image").to_string(),
        output_spacing_mm,
        output_origin_mm: a.floats::<3>("OutputOrigin")?,
        output_extent: a.ints::<6>("OutputExtent")?,
        clip_rectangle_origin: a.ints::<2>("ClipRectangleOrigin")?,
        clip_rectangle_size: a.ints::<2>("ClipRectangleSize")?,
        fan_angles_deg,
        fan_origin_pixel,
        fan_radius_start_pixel: a.float("FanRadiusStartPixel")?,
        fan_radius_stop_pixel,
        enable_fan_angles_auto_detect,
        fan_angles_auto_detect_brightness_threshold: a.float("FanAnglesAutoDetectBrightnessThreshold")?,
        fan_angles_auto_detect_filter_radius_pixel: a.int("FanAnglesAutoDetectFilterRadiusPixel")?,
        interpolation,
        optimization,
        compounding_mode,
        compounding_mode_source,
        number_of_threads: a.int("NumberOfThreads")?,
        fill_holes,
        hole_filling,
        pixel_rejection_threshold: a.float("PixelRejectionThreshold")?,
        skip_interval,
        importance_mask_filename,
        recompute_output_spacing,
        unrecognized,
        unknown_attributes,
        warnings,
    })
}
