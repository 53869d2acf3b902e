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
//!
//! Parts: `xml` (a small DOM over quick-xml), `coordinates` (`CoordinateDefinitions`), `reconstruction`
//! (`VolumeReconstruction`, its enumerations and PLUS's fallback rules), `hole_filling`
//! (`HoleFillingElement`s), `attributes` (typed, checked attribute values and PLUS's warnings).

mod attributes;
mod coordinates;
mod hole_filling;
mod reconstruction;
mod xml;

pub use coordinates::ConfigTransform;
pub use hole_filling::{HoleFillingType, PlusHoleFillingElement};
pub use reconstruction::{
    CompoundingMode, CompoundingModeSource, Interpolation, Optimization, PlusReconstructionConfig,
    UnrecognizedValue,
};

use std::path::{Path, PathBuf};

use crate::io::ReadLimits;
use crate::io::error::{IoError, os_error};
use crate::io::transforms::{ToolStatus, TransformOrigin, TransformRepository};
use coordinates::read_coordinate_definitions;
use reconstruction::read_reconstruction;
use xml::parse_xml;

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
