//! `HoleFilling/HoleFillingElement`: the hole-filling kernels of a `VolumeReconstruction`, with
//! `vtkIGSIOFillHolesInVolume`'s defaults and the attributes each type requires.

use std::path::Path;

use super::attributes::{Attrs, match_enum};
use super::bad_value;
use super::reconstruction::UnrecognizedValue;
use super::xml::XmlElement;
use crate::io::error::IoError;
use crate::io::text::eq_ignore_case;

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

/// `vtkIGSIOFillHolesInVolume::ReadConfiguration`.
pub(super) fn read_hole_filling(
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
