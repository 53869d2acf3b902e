//! PLUS XML configuration files: the `CoordinateDefinitions` transforms (calibrations) and the
//! `VolumeReconstruction` element, read the way IGSIO's `vtkIGSIOTransformRepository` and
//! `vtkIGSIOVolumeReconstructor::ReadConfiguration` read them.
//!
//! ```text
//!  <PlusConfiguration>
//!    <CoordinateDefinitions>
//!      <Transform From="Image" To="Probe" Matrix="16 numbers, row-major" Error=".." Date=".."/>
//!    </CoordinateDefinitions>
//!    <VolumeReconstruction OutputSpacing="0.5 0.5 0.5" CompoundingMode="MEAN" FillHoles="ON" ...>
//!      <HoleFilling><HoleFillingElement Type="STICK" StickLengthLimit="9" NumberOfSticksToUse="1"/></HoleFilling>
//!    </VolumeReconstruction>
//!  </PlusConfiguration>
//! ```
//!
//! Values are resolved as PLUS resolves them (defaults, deprecated attributes, the compounding-mode
//! fallback); everything PLUS would only warn about is kept visible in `warnings`, and enumerated
//! values PLUS does not recognise are listed in `unrecognized`, so the caller can refuse them.
//! Numbers that do not parse are errors (PLUS would silently read a prefix).

use std::path::{Path, PathBuf};

use nalgebra::Matrix4;
use quick_xml::XmlVersion;
use quick_xml::events::{BytesStart, Event};

use crate::io::ReadLimits;
use crate::io::error::{IoError, os_error};
use crate::io::text::{eq_ignore_case, parse_f64s, parse_i64s};
use crate::io::transforms::{ToolStatus, TransformName, TransformOrigin, TransformRepository};

/// A parsed PLUS configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct PlusConfig {
    /// `CoordinateDefinitions/Transform`, in file order.
    pub transforms: Vec<ConfigTransform>,
    /// The first `VolumeReconstruction` element of the document, wherever it is nested.
    pub reconstruction: Option<PlusReconstructionConfig>,
    /// The file it was read from.
    pub source: PathBuf,
    /// Things PLUS would warn about outside `VolumeReconstruction`.
    pub warnings: Vec<String>,
}

/// A `CoordinateDefinitions/Transform` element.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigTransform {
    /// `From` -> `To`.
    pub name: TransformName,
    /// `Matrix` (PLUS `FromToTo` = marus `to_from_from`).
    pub matrix: Matrix4<f64>,
    /// `Persistent` (true unless `FALSE`).
    pub persistent: bool,
    /// `Status`, when given (OK otherwise).
    pub status: Option<ToolStatus>,
    /// `Error` (calibration error, mm).
    pub error: Option<f64>,
    /// `Date`.
    pub date: Option<String>,
}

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

/// `HoleFillingElement/@Type`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoleFillingType {
    /// `GAUSSIAN`.
    Gaussian,
    /// `GAUSSIAN_ACCUMULATION`.
    GaussianAccumulation,
    /// `DISTANCE_WEIGHT_INVERSE`.
    DistanceWeightInverse,
    /// `NEAREST_NEIGHBOR` (also what PLUS uses for an unknown type, after logging an error).
    NearestNeighbor,
    /// `STICK`.
    Stick,
}

/// One `HoleFillingElement`, with `vtkIGSIOFillHolesInVolume`'s defaults for what its type does not read.
#[derive(Debug, Clone, PartialEq)]
pub struct PlusHoleFillingElement {
    /// The kernel.
    pub kind: HoleFillingType,
    /// `Size` (`GAUSSIAN*`, `DISTANCE_WEIGHT_INVERSE`, `NEAREST_NEIGHBOR`; default 3).
    pub size: i32,
    /// `Stdev` (GAUSSIAN*; default 0).
    pub stdev: f32,
    /// `MinimumKnownVoxelsRatio` (`GAUSSIAN*`, `DISTANCE_WEIGHT_INVERSE`, `NEAREST_NEIGHBOR`; default 0).
    pub minimum_known_voxels_ratio: f32,
    /// `StickLengthLimit` (STICK; default 0).
    pub stick_length_limit: i32,
    /// `NumberOfSticksToUse` (STICK; default 1).
    pub number_of_sticks_to_use: i32,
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

// ---------------------------------------------------------------------------------------------
// A small DOM over quick-xml.

#[derive(Debug, Clone, PartialEq)]
struct XmlElement {
    name: String,
    attributes: Vec<(String, String)>,
    children: Vec<XmlElement>,
}

impl XmlElement {
    fn attribute(&self, name: &str) -> Option<&str> {
        self.attributes
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }

    /// Depth-first, document order.
    fn find(&self, name: &str) -> Option<&XmlElement> {
        if self.name == name {
            return Some(self);
        }
        let mut stack: Vec<&XmlElement> = self.children.iter().rev().collect();
        while let Some(e) = stack.pop() {
            if e.name == name {
                return Some(e);
            }
            stack.extend(e.children.iter().rev());
        }
        None
    }

    fn count(&self, name: &str) -> usize {
        let mut n = 0;
        let mut stack = vec![self];
        while let Some(e) = stack.pop() {
            if e.name == name {
                n += 1;
            }
            stack.extend(e.children.iter());
        }
        n
    }
}

fn element_from(start: &BytesStart<'_>, path: &Path) -> Result<XmlElement, IoError> {
    let xml_error = |e: &dyn std::fmt::Display| IoError::Xml {
        path: path.to_path_buf(),
        problem: e.to_string(),
    };
    let name = start.name().as_ref().to_owned();
    let mut attributes = Vec::new();
    for attr in start.attributes() {
        let attr = attr.map_err(|e| xml_error(&e))?;
        let key = attr.key.as_ref().to_owned();
        let value = attr
            .normalized_value(XmlVersion::Implicit1_0)
            .map_err(|e| xml_error(&format!("attribute {key} of <{name}>: {e}")))?
            .into_owned();
        attributes.push((key, value));
    }
    Ok(XmlElement {
        name,
        attributes,
        children: Vec::new(),
    })
}

fn parse_xml(bytes: &[u8], path: &Path, limits: &ReadLimits) -> Result<XmlElement, IoError> {
    let mut reader = quick_xml::Reader::from_reader(bytes);
    let mut buf = Vec::new();
    let mut stack: Vec<XmlElement> = Vec::new();
    let mut root: Option<XmlElement> = None;
    loop {
        let position = reader.buffer_position();
        let event = reader.read_event_into(&mut buf).map_err(|e| IoError::Xml {
            path: path.to_path_buf(),
            problem: format!("at byte {position}: {e}"),
        })?;
        match event {
            Event::Start(start) => {
                if stack.len() >= limits.max_xml_depth {
                    return Err(IoError::Xml {
                        path: path.to_path_buf(),
                        problem: format!("elements nested deeper than {} levels", limits.max_xml_depth),
                    });
                }
                stack.push(element_from(&start, path)?);
            }
            Event::Empty(start) => {
                let e = element_from(&start, path)?;
                match stack.last_mut() {
                    Some(parent) => parent.children.push(e),
                    None if root.is_none() => root = Some(e),
                    None => {}
                }
            }
            Event::End(_) => {
                let Some(done) = stack.pop() else {
                    return Err(IoError::Xml {
                        path: path.to_path_buf(),
                        problem: format!("at byte {position}: closing tag without an opening tag"),
                    });
                };
                match stack.last_mut() {
                    Some(parent) => parent.children.push(done),
                    None if root.is_none() => root = Some(done),
                    None => {}
                }
            }
            Event::Eof => break,
            _ => {}
        }
        buf.clear();
    }
    if let Some(open) = stack.last() {
        return Err(IoError::Xml {
            path: path.to_path_buf(),
            problem: format!("the document ends inside <{}>", open.name),
        });
    }
    root.ok_or_else(|| IoError::Xml {
        path: path.to_path_buf(),
        problem: "no root element".to_string(),
    })
}

// ---------------------------------------------------------------------------------------------

/// Reads a PLUS configuration file.
pub fn read_plus_config(path: &Path) -> Result<PlusConfig, IoError> {
    read_plus_config_with_limits(path, &ReadLimits::default())
}

/// Reads a PLUS configuration file with explicit limits.
pub fn read_plus_config_with_limits(path: &Path, limits: &ReadLimits) -> Result<PlusConfig, IoError> {
    let len = std::fs::metadata(path).map_err(|e| os_error(path, e))?.len();
    if len > limits.max_config_bytes {
        return Err(IoError::TooLarge {
            path: path.to_path_buf(),
            what: "the configuration file".to_string(),
            needed_bytes: u128::from(len),
            cap_bytes: u128::from(limits.max_config_bytes),
        });
    }
    let bytes = std::fs::read(path).map_err(|e| os_error(path, e))?;
    parse_plus_config_from_bytes(&bytes, path, limits)
}

/// Parses a PLUS configuration from bytes; `name` is used in messages.
pub fn parse_plus_config_from_bytes(
    bytes: &[u8],
    name: &Path,
    limits: &ReadLimits,
) -> Result<PlusConfig, IoError> {
    if bytes.len() as u64 > limits.max_config_bytes {
        return Err(IoError::TooLarge {
            path: name.to_path_buf(),
            what: "the configuration".to_string(),
            needed_bytes: bytes.len() as u128,
            cap_bytes: u128::from(limits.max_config_bytes),
        });
    }
    let root = parse_xml(bytes, name, limits)?;
    let mut warnings = Vec::new();
    let transforms = match root.find("CoordinateDefinitions") {
        Some(defs) => read_coordinate_definitions(defs, name)?,
        None => Vec::new(),
    };
    // Check the calibration graph the way PLUS builds it (no duplicates in both directions, no loops).
    let mut repo = TransformRepository::new();
    for t in &transforms {
        repo.set_transform(
            &t.name,
            t.matrix,
            t.status.unwrap_or(ToolStatus::Ok),
            TransformOrigin::Config,
        )
        .map_err(|source| IoError::Transform {
            path: name.to_path_buf(),
            frame: None,
            source,
        })?;
    }
    let reconstruction = match root.find("VolumeReconstruction") {
        Some(e) => {
            let n = root.count("VolumeReconstruction");
            if n > 1 {
                warnings.push(format!(
                    "{n} VolumeReconstruction elements: the first one in document order is used"
                ));
            }
            Some(read_reconstruction(e, name)?)
        }
        None => None,
    };
    Ok(PlusConfig {
        transforms,
        reconstruction,
        source: name.to_path_buf(),
        warnings,
    })
}

fn bad_value(path: &Path, element: &str, attribute: &str, value: &str, problem: &str) -> IoError {
    IoError::BadConfigValue {
        path: path.to_path_buf(),
        element: element.to_string(),
        attribute: attribute.to_string(),
        value: value.to_string(),
        problem: problem.to_string(),
    }
}

fn read_coordinate_definitions(defs: &XmlElement, path: &Path) -> Result<Vec<ConfigTransform>, IoError> {
    let mut out = Vec::new();
    for e in defs
        .children
        .iter()
        .filter(|e| eq_ignore_case(&e.name, "Transform"))
    {
        let from = e.attribute("From").ok_or_else(|| {
            bad_value(
                path,
                "Transform",
                "From",
                "",
                "missing (each Transform needs From and To)",
            )
        })?;
        let to = e.attribute("To").ok_or_else(|| {
            bad_value(
                path,
                "Transform",
                "To",
                "",
                "missing (each Transform needs From and To)",
            )
        })?;
        if from.is_empty() || to.is_empty() {
            return Err(bad_value(
                path,
                "Transform",
                "From/To",
                &format!("{from}/{to}"),
                "empty frame name",
            ));
        }
        let name = TransformName::new(from, to);
        let matrix_text = e.attribute("Matrix").ok_or_else(|| {
            bad_value(
                path,
                "Transform",
                "Matrix",
                "",
                &format!("missing for the {name} transform"),
            )
        })?;
        let numbers = parse_f64s(matrix_text).filter(|v| v.len() == 16).ok_or_else(|| {
            bad_value(
                path,
                "Transform",
                "Matrix",
                matrix_text,
                &format!("{name}: expected 16 numbers (row-major 4x4)"),
            )
        })?;
        let error = match e.attribute("Error") {
            None => None,
            Some(v) => Some(
                v.trim()
                    .parse::<f64>()
                    .map_err(|_| bad_value(path, "Transform", "Error", v, "not a number"))?,
            ),
        };
        out.push(ConfigTransform {
            name,
            matrix: Matrix4::from_row_slice(&numbers),
            persistent: !e
                .attribute("Persistent")
                .is_some_and(|v| eq_ignore_case(v, "FALSE")),
            status: e.attribute("Status").map(ToolStatus::parse),
            error,
            date: e.attribute("Date").map(str::to_string),
        });
    }
    Ok(out)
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

struct Attrs<'a> {
    element: &'a XmlElement,
    path: &'a Path,
}

impl Attrs<'_> {
    fn floats<const N: usize>(&self, name: &str) -> Result<Option<[f64; N]>, IoError> {
        let Some(v) = self.element.attribute(name) else {
            return Ok(None);
        };
        parse_f64s(v)
            .and_then(|x| <[f64; N]>::try_from(x).ok())
            .filter(|x| x.iter().all(|f| f.is_finite()))
            .map(Some)
            .ok_or_else(|| {
                bad_value(
                    self.path,
                    &self.element.name,
                    name,
                    v,
                    &format!("expected {N} finite numbers"),
                )
            })
    }

    fn ints<const N: usize>(&self, name: &str) -> Result<Option<[i32; N]>, IoError> {
        let Some(v) = self.element.attribute(name) else {
            return Ok(None);
        };
        parse_i64s(v)
            .and_then(|x| {
                x.into_iter()
                    .map(|i| i32::try_from(i).ok())
                    .collect::<Option<Vec<_>>>()
            })
            .and_then(|x| <[i32; N]>::try_from(x).ok())
            .map(Some)
            .ok_or_else(|| {
                bad_value(
                    self.path,
                    &self.element.name,
                    name,
                    v,
                    &format!("expected {N} integers"),
                )
            })
    }

    fn float(&self, name: &str) -> Result<Option<f64>, IoError> {
        Ok(self.floats::<1>(name)?.map(|[v]| v))
    }

    fn int(&self, name: &str) -> Result<Option<i32>, IoError> {
        Ok(self.ints::<1>(name)?.map(|[v]| v))
    }
}

/// Collects what PLUS would only warn about.
struct Notes<'a> {
    warnings: &'a mut Vec<String>,
    unrecognized: &'a mut Vec<UnrecognizedValue>,
}

impl Notes<'_> {
    /// An enumerated attribute, matched case-insensitively like PLUS's `XML_READ_ENUM*` macros;
    /// `None` when absent or not recognised (then recorded).
    fn enumerated<T: Copy>(
        &mut self,
        e: &XmlElement,
        name: &str,
        options: &[(&str, T)],
        plus_uses: &str,
    ) -> Option<T> {
        let v = e.attribute(name)?;
        let found = match_enum(v, options);
        if found.is_none() {
            let expected: Vec<&str> = options.iter().map(|(s, _)| *s).collect();
            self.warnings.push(format!(
                "{name}=\"{v}\" is not one of {}: PLUS keeps {plus_uses}",
                expected.join(", ")
            ));
            self.unrecognized.push(UnrecognizedValue {
                attribute: format!("{}/{name}", e.name),
                value: v.to_string(),
                plus_uses: plus_uses.to_string(),
            });
        }
        found
    }
}

/// Matches `value` against PLUS's strings (case-insensitive).
fn match_enum<T: Copy>(value: &str, options: &[(&str, T)]) -> Option<T> {
    options
        .iter()
        .find(|(s, _)| eq_ignore_case(s, value.trim()))
        .map(|(_, v)| *v)
}

fn read_reconstruction(e: &XmlElement, path: &Path) -> Result<PlusReconstructionConfig, IoError> {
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

/// `vtkIGSIOFillHolesInVolume::ReadConfiguration`.
fn read_hole_filling(
    hf: &XmlElement,
    path: &Path,
    warnings: &mut Vec<String>,
    unrecognized: &mut Vec<UnrecognizedValue>,
) -> Result<Vec<PlusHoleFillingElement>, IoError> {
    let mut out = Vec::new();
    for (index, e) in hf
        .children
        .iter()
        .filter(|c| eq_ignore_case(&c.name, "HoleFillingElement"))
        .enumerate()
    {
        let a = Attrs { element: e, path };
        let type_text = e.attribute("Type").ok_or_else(|| {
            bad_value(path, "HoleFillingElement", "Type", "", &format!("missing in element {index} (GAUSSIAN, GAUSSIAN_ACCUMULATION, DISTANCE_WEIGHT_INVERSE, NEAREST_NEIGHBOR or STICK)"))
        })?;
        let kind = match_enum(
            type_text,
            &[
                ("GAUSSIAN", HoleFillingType::Gaussian),
                ("GAUSSIAN_ACCUMULATION", HoleFillingType::GaussianAccumulation),
                ("STICK", HoleFillingType::Stick),
                ("NEAREST_NEIGHBOR", HoleFillingType::NearestNeighbor),
                ("DISTANCE_WEIGHT_INVERSE", HoleFillingType::DistanceWeightInverse),
            ],
        )
        .unwrap_or_else(|| {
            warnings.push(format!(
                "HoleFillingElement {index}: unknown Type \"{type_text}\": PLUS logs an error and uses NEAREST_NEIGHBOR"
            ));
            unrecognized.push(UnrecognizedValue {
                attribute: format!("HoleFillingElement[{index}]/Type"),
                value: type_text.to_string(),
                plus_uses: "NEAREST_NEIGHBOR".to_string(),
            });
            HoleFillingType::NearestNeighbor
        });
        let mut element = PlusHoleFillingElement {
            kind,
            size: 3,
            stdev: 0.0,
            minimum_known_voxels_ratio: 0.0,
            stick_length_limit: 0,
            number_of_sticks_to_use: 1,
        };
        let required = |value: Option<f64>, name: &str| {
            value.ok_or_else(|| {
                bad_value(
                    path,
                    "HoleFillingElement",
                    name,
                    "",
                    &format!("missing in element {index} ({type_text} needs it)"),
                )
            })
        };
        let required_int = |value: Option<i32>, name: &str| {
            value.ok_or_else(|| {
                bad_value(
                    path,
                    "HoleFillingElement",
                    name,
                    "",
                    &format!("missing in element {index} ({type_text} needs it)"),
                )
            })
        };
        match kind {
            HoleFillingType::Gaussian
            | HoleFillingType::GaussianAccumulation
            | HoleFillingType::DistanceWeightInverse
            | HoleFillingType::NearestNeighbor => {
                if matches!(
                    kind,
                    HoleFillingType::Gaussian | HoleFillingType::GaussianAccumulation
                ) {
                    element.stdev = required(a.float("Stdev")?, "Stdev")? as f32;
                }
                element.size = required_int(a.int("Size")?, "Size")?;
                element.minimum_known_voxels_ratio =
                    required(a.float("MinimumKnownVoxelsRatio")?, "MinimumKnownVoxelsRatio")? as f32;
            }
            HoleFillingType::Stick => {
                element.stick_length_limit = required_int(a.int("StickLengthLimit")?, "StickLengthLimit")?;
                element.number_of_sticks_to_use =
                    required_int(a.int("NumberOfSticksToUse")?, "NumberOfSticksToUse")?;
            }
        }
        out.push(element);
    }
    Ok(out)
}
