//! `CoordinateDefinitions`: the configuration's fixed transforms (calibrations), each `From`/`To` pair
//! with its row-major matrix, read as IGSIO's `vtkIGSIOTransformRepository` reads them.

use std::path::Path;

use nalgebra::Matrix4;

use super::bad_value;
use super::xml::XmlElement;
use crate::io::error::IoError;
use crate::io::text::{eq_ignore_case, parse_f64s};
use crate::io::transforms::{ToolStatus, TransformName};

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

pub(super) fn read_coordinate_definitions(
    defs: &XmlElement,
    path: &Path,
) -> Result<Vec<ConfigTransform>, IoError> {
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
