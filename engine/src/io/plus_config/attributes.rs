//! Attribute values of one element read as PLUS reads them, but checked: numbers that do not parse are
//! errors naming the element and attribute, and an enumerated value PLUS does not recognise is kept
//! as a warning and an [`UnrecognizedValue`] for the caller to refuse.

use std::path::Path;

use super::bad_value;
use super::reconstruction::UnrecognizedValue;
use super::xml::XmlElement;
use crate::io::error::IoError;
use crate::io::text::{eq_ignore_case, parse_f64s, parse_i64s};

pub(super) struct Attrs<'a> {
    pub(super) element: &'a XmlElement,
    pub(super) path: &'a Path,
}

impl Attrs<'_> {
    pub(super) fn floats<const N: usize>(&self, name: &str) -> Result<Option<[f64; N]>, IoError> {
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

    pub(super) fn ints<const N: usize>(&self, name: &str) -> Result<Option<[i32; N]>, IoError> {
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

    pub(super) fn float(&self, name: &str) -> Result<Option<f64>, IoError> {
        Ok(self.floats::<1>(name)?.map(|[v]| v))
    }

    pub(super) fn int(&self, name: &str) -> Result<Option<i32>, IoError> {
        Ok(self.ints::<1>(name)?.map(|[v]| v))
    }
}

/// Collects what PLUS would only warn about.
pub(super) struct Notes<'a> {
    pub(super) warnings: &'a mut Vec<String>,
    pub(super) unrecognized: &'a mut Vec<UnrecognizedValue>,
}

impl Notes<'_> {
    /// An enumerated attribute, matched case-insensitively like PLUS's `XML_READ_ENUM*` macros;
    /// `None` when absent or not recognised (then recorded).
    pub(super) fn enumerated<T: Copy>(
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
pub(super) fn match_enum<T: Copy>(value: &str, options: &[(&str, T)]) -> Option<T> {
    options
        .iter()
        .find(|(s, _)| eq_ignore_case(s, value.trim()))
        .map(|(_, v)| *v)
}
