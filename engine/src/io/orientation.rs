//! PLUS's ultrasound image orientations (`UltrasoundImageOrientation`) and the flips that bring a
//! frame into the orientation PLUS keeps in memory (MF for B-mode), exactly as IGSIO's
//! `igsioVideoFrame::GetFlipAxes` decides them.
//!
//! ```text
//!  MF: x = Marked transducer side -> unmarked, y = Far (depth grows downwards)   <- what compounding expects
//!  UF: x mirrored (flip columns)      MN: y mirrored (flip rows)      UN: both
//! ```
//!
//! IGSIO's enum gives some names the same value (`MF` = `MFA`, `UF` = `UFD`, `UN` = `UNA`, `MN` = `MND`);
//! this module keeps that aliasing, so a name PLUS treats as "the same orientation" is the same here,
//! and a conversion PLUS refuses (e.g. `MNA` -> `MF`) is refused here too.

/// An `UltrasoundImageOrientation` value, with IGSIO's aliases folded together.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum UsImageOrientation {
    /// Undefined (`XX`, or a value PLUS does not know).
    Undefined,
    /// `UF` (= `UFD`).
    Uf,
    /// `UFA`.
    Ufa,
    /// `UN` (= `UNA`).
    Un,
    /// `UND`.
    Und,
    /// `MF` (= `MFA`): the B-mode orientation in memory.
    Mf,
    /// `MFD`.
    Mfd,
    /// `AMF`.
    Amf,
    /// `MN` (= `MND`).
    Mn,
    /// `MNA`.
    Mna,
    /// `FU` (RF data).
    Fu,
    /// `NU` (RF data).
    Nu,
    /// `FM` (RF data): the RF orientation in memory.
    Fm,
    /// `NM` (RF data).
    Nm,
    /// `AUF`.
    Auf,
    /// `AMN`.
    Amn,
    /// `AUN`.
    Aun,
}

impl UsImageOrientation {
    /// Parses like `igsioCommon::GetUsImageOrientationFromString` (case-insensitive); unknown
    /// strings give [`UsImageOrientation::Undefined`].
    pub fn parse(s: &str) -> Self {
        use UsImageOrientation as O;
        match s.trim().to_ascii_uppercase().as_str() {
            "UF" | "UFD" => O::Uf,
            "UN" | "UNA" => O::Un,
            "MF" | "MFA" => O::Mf,
            "MN" | "MND" => O::Mn,
            "UFA" => O::Ufa,
            "MNA" => O::Mna,
            "UND" => O::Und,
            "MFD" => O::Mfd,
            "FU" => O::Fu,
            "NU" => O::Nu,
            "FM" => O::Fm,
            "NM" => O::Nm,
            "AMF" => O::Amf,
            "AUF" => O::Auf,
            "AMN" => O::Amn,
            "AUN" => O::Aun,
            _ => O::Undefined,
        }
    }

    /// The name IGSIO writes (`GetStringFromUsImageOrientation`): the aliased values come out with
    /// their three-letter names, so MF is written `MFA`, as in every file PLUS writes.
    pub fn igsio_name(self) -> &'static str {
        use UsImageOrientation as O;
        match self {
            O::Undefined => "XX",
            O::Uf => "UFD",
            O::Ufa => "UFA",
            O::Un => "UNA",
            O::Und => "UND",
            O::Mf => "MFA",
            O::Mfd => "MFD",
            O::Amf => "AMF",
            O::Mn => "MND",
            O::Mna => "MNA",
            O::Fu => "FU",
            O::Nu => "NU",
            O::Fm => "FM",
            O::Nm => "NM",
            O::Auf => "AUF",
            O::Amn => "AMN",
            O::Aun => "AUN",
        }
    }
}

/// An `UltrasoundImageType` value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum UsImageType {
    /// Undefined (`XX` or unknown).
    Undefined,
    /// B-mode.
    Brightness,
    /// RF, real samples.
    RfReal,
    /// RF, I and Q samples interleaved in a line.
    RfIqLine,
    /// RF, a line of I samples then a line of Q samples.
    RfILineQLine,
    /// RGB colour.
    RgbColor,
}

impl UsImageType {
    /// Parses like `igsioCommon::GetUsImageTypeFromString` (optional `US_IMG_` prefix, case-insensitive).
    pub fn parse(s: &str) -> Self {
        let upper = s.trim().to_ascii_uppercase();
        let name = upper.strip_prefix("US_IMG_").unwrap_or(&upper);
        match name {
            "BRIGHTNESS" => UsImageType::Brightness,
            "RF_REAL" => UsImageType::RfReal,
            "RF_IQ_LINE" => UsImageType::RfIqLine,
            "RF_I_LINE_Q_LINE" => UsImageType::RfILineQLine,
            "RGB_COLOR" => UsImageType::RgbColor,
            _ => UsImageType::Undefined,
        }
    }

    /// The name IGSIO writes.
    pub fn igsio_name(self) -> &'static str {
        match self {
            UsImageType::Undefined => "XX",
            UsImageType::Brightness => "BRIGHTNESS",
            UsImageType::RfReal => "RF_REAL",
            UsImageType::RfIqLine => "RF_IQ_LINE",
            UsImageType::RfILineQLine => "RF_I_LINE_Q_LINE",
            UsImageType::RgbColor => "RGB_COLOR",
        }
    }

    /// The orientation PLUS converts frames of this type to when it reads them: MF for B-mode and
    /// colour, FM for RF; for an undefined type, the orientation in the file (no conversion).
    pub fn orientation_in_memory(self, in_file: UsImageOrientation) -> UsImageOrientation {
        match self {
            UsImageType::Brightness | UsImageType::RgbColor => UsImageOrientation::Mf,
            UsImageType::RfReal | UsImageType::RfIqLine | UsImageType::RfILineQLine => UsImageOrientation::Fm,
            UsImageType::Undefined => in_file,
        }
    }
}

/// The reordering that converts one orientation into another (`igsioVideoFrame::FlipInfoType`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[allow(
    clippy::struct_excessive_bools,
    reason = "mirrors IGSIO's FlipInfoType field by field"
)]
pub struct FlipInfo {
    /// Reverse the columns.
    pub horizontal: bool,
    /// Reverse the rows.
    pub vertical: bool,
    /// Reverse the slices (a no-op for 2D frames).
    pub elevational: bool,
    /// Transpose KIJ -> IJK (only meaningful for 3D frames).
    pub transpose: bool,
    /// RF I-line/Q-line data: rows move in pairs.
    pub double_row: bool,
    /// RF IQ-interleaved data: columns move in pairs.
    pub double_column: bool,
}

/// Why two orientations cannot be converted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum FlipError {
    /// The input orientation is undefined.
    UndefinedInput,
    /// RF data must have its scan lines in image rows (FM, FU, NM, NU).
    RfNotInRows,
    /// PLUS has no rule for this pair.
    NoRule,
}

/// `igsioVideoFrame::GetFlipAxes`: the flips from `from` (with image type `image_type`) to `to`.
pub(crate) fn flip_axes(
    from: UsImageOrientation,
    image_type: UsImageType,
    to: UsImageOrientation,
) -> Result<FlipInfo, FlipError> {
    use UsImageOrientation as O;
    let mut info = FlipInfo::default();
    let rf_in_rows = matches!(from, O::Fm | O::Fu | O::Nm | O::Nu);
    match image_type {
        UsImageType::RfILineQLine if rf_in_rows => info.double_row = true,
        UsImageType::RfIqLine if rf_in_rows => info.double_column = true,
        UsImageType::RfILineQLine | UsImageType::RfIqLine => return Err(FlipError::RfNotInRows),
        _ => {}
    }
    if from == O::Undefined {
        return Err(FlipError::UndefinedInput);
    }
    // IGSIO logs an error for an undefined target but goes on without flipping.
    if to == O::Undefined || from == to {
        return Ok(info);
    }
    let pair = (from, to);
    let any = |list: &[(O, O)]| list.contains(&pair);
    if any(&[
        (O::Uf, O::Mf),
        (O::Mf, O::Uf),
        (O::Un, O::Mn),
        (O::Mn, O::Un),
        (O::Fu, O::Nu),
        (O::Nu, O::Fu),
        (O::Fm, O::Nm),
        (O::Nm, O::Fm),
    ]) {
        info.horizontal = true;
    } else if any(&[
        (O::Uf, O::Un),
        (O::Mf, O::Mn),
        (O::Un, O::Uf),
        (O::Mn, O::Mf),
        (O::Fu, O::Fm),
        (O::Nu, O::Nm),
        (O::Fm, O::Fu),
        (O::Nm, O::Nu),
    ]) {
        info.vertical = true;
    } else if any(&[
        (O::Ufa, O::Uf),
        (O::Uf, O::Ufa),
        (O::Mf, O::Mfd),
        (O::Mfd, O::Mf),
        (O::Un, O::Und),
        (O::Und, O::Un),
        (O::Mna, O::Mn),
        (O::Mn, O::Mna),
    ]) {
        info.elevational = true;
    } else if any(&[
        (O::Uf, O::Mn),
        (O::Mf, O::Un),
        (O::Un, O::Mf),
        (O::Mn, O::Uf),
        (O::Fu, O::Nm),
        (O::Nu, O::Fm),
        (O::Fm, O::Nu),
        (O::Nm, O::Fu),
    ]) {
        info.horizontal = true;
        info.vertical = true;
    } else if any(&[(O::Ufa, O::Mfd), (O::Mfd, O::Ufa)]) {
        // IGSIO also lists (UNA, MND) here, which its aliasing makes unreachable.
        info.horizontal = true;
        info.elevational = true;
    } else if any(&[(O::Ufa, O::Und), (O::Und, O::Ufa)]) {
        info.vertical = true;
        info.elevational = true;
    } else if any(&[(O::Ufa, O::Mn), (O::Mn, O::Ufa)]) {
        info.horizontal = true;
        info.vertical = true;
        info.elevational = true;
    } else if any(&[(O::Amf, O::Mf), (O::Mf, O::Amf)]) {
        info.transpose = true;
    } else {
        return Err(FlipError::NoRule);
    }
    Ok(info)
}

/// Why a flip cannot be applied to a 2D frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ApplyFlipError {
    /// A transpose needs 3D frames.
    TransposeOf2d,
    /// Pairs of rows (or columns) need an even count.
    OddPairs,
}

/// Applies `info` to a single-slice, one-byte-per-pixel image in place.
///
/// Flips are done on "units" along "logical rows", which is how IGSIO's `FlipClipImageGeneric`
/// treats RF data: with `double_row` a logical row is a pair of image rows (so a horizontal flip
/// reverses the 2W samples of the pair, swapping the I and Q lines as IGSIO does); with
/// `double_column` a unit is a pair of pixels (IQ samples stay together; IGSIO's own loop for this
/// case over-runs its buffer, the intended reordering is done here).
pub(crate) fn apply_flip_2d(
    pixels: &mut [u8],
    width: usize,
    height: usize,
    info: FlipInfo,
) -> Result<(), ApplyFlipError> {
    if info.transpose {
        return Err(ApplyFlipError::TransposeOf2d);
    }
    if !info.horizontal && !info.vertical {
        // Elevational flips reorder slices: nothing to do for one slice.
        return Ok(());
    }
    let (rows, row_len, unit) = if info.double_row {
        if !height.is_multiple_of(2) {
            return Err(ApplyFlipError::OddPairs);
        }
        (height / 2, width * 2, 1)
    } else if info.double_column {
        if !width.is_multiple_of(2) {
            return Err(ApplyFlipError::OddPairs);
        }
        (height, width, 2)
    } else {
        (height, width, 1)
    };
    if info.vertical {
        for r in 0..rows / 2 {
            let (top, bottom) = pixels.split_at_mut((rows - 1 - r) * row_len);
            top[r * row_len..(r + 1) * row_len].swap_with_slice(&mut bottom[..row_len]);
        }
    }
    if info.horizontal {
        for row in pixels.chunks_exact_mut(row_len).take(rows) {
            if unit == 1 {
                row.reverse();
            } else {
                let units = row_len / unit;
                for u in 0..units / 2 {
                    let (a, b) = (u * unit, (units - 1 - u) * unit);
                    for k in 0..unit {
                        row.swap(a + k, b + k);
                    }
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use UsImageOrientation as O;

    #[test]
    fn bmode_conversions_to_mf_follow_igsio() {
        let t = UsImageType::Brightness;
        let f = |o| flip_axes(o, t, O::Mf);
        assert_eq!(f(O::Mf), Ok(FlipInfo::default()));
        assert_eq!(
            f(O::Uf),
            Ok(FlipInfo {
                horizontal: true,
                ..FlipInfo::default()
            })
        );
        assert_eq!(
            f(O::Mn),
            Ok(FlipInfo {
                vertical: true,
                ..FlipInfo::default()
            })
        );
        assert_eq!(
            f(O::Un),
            Ok(FlipInfo {
                horizontal: true,
                vertical: true,
                ..FlipInfo::default()
            })
        );
        // IGSIO has no rule for these, its aliasing notwithstanding.
        assert_eq!(f(O::Mna), Err(FlipError::NoRule));
        assert_eq!(f(O::Ufa), Err(FlipError::NoRule));
        assert_eq!(f(O::Undefined), Err(FlipError::UndefinedInput));
        assert_eq!(O::parse("mfa"), O::Mf);
        assert_eq!(O::parse("MND"), O::Mn);
        assert_eq!(O::Mf.igsio_name(), "MFA");
    }

    #[test]
    fn rf_pairs_move_together() {
        // 2 columns x 4 rows as I/Q line pairs: rows (I0 Q0) (I1 Q1).
        let mut px: Vec<u8> = (0..8).collect();
        let info = flip_axes(O::Nm, UsImageType::RfILineQLine, O::Fm).unwrap();
        assert!(info.horizontal && info.double_row);
        apply_flip_2d(&mut px, 2, 4, info).unwrap();
        // Each 4-sample pair [a b c d] is reversed to [d c b a], as IGSIO does.
        assert_eq!(px, vec![3, 2, 1, 0, 7, 6, 5, 4]);

        let mut px: Vec<u8> = (0..8).collect();
        let info = flip_axes(O::Nm, UsImageType::RfIqLine, O::Fm).unwrap();
        assert!(info.double_column);
        apply_flip_2d(&mut px, 4, 2, info).unwrap();
        assert_eq!(px, vec![2, 3, 0, 1, 6, 7, 4, 5]);
        assert_eq!(
            flip_axes(O::Mf, UsImageType::RfIqLine, O::Fm),
            Err(FlipError::RfNotInRows)
        );
    }
}
