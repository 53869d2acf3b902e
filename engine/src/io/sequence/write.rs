//! Writing a sequence the way IGSIO's `vtkIGSIOMetaImageSequenceIO` writes it: the header keys in its
//! order, the padded lines it may rewrite later, per-frame fields sorted with `ImageStatus` last, and
//! zlib-compressed or raw pixel data, in the `.mha` or beside an `.mhd`.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::Path;

use flate2::Compression;

use super::{Sequence, SequenceFrame, ends_with_ignore_case};
use crate::io::deflate::ZlibWriter;
use crate::io::error::{IoError, os_error};
use crate::io::metaio;
use crate::io::orientation::{UsImageOrientation, UsImageType};
use crate::io::text::{eq_ignore_case, format_f64};
use crate::io::transforms::TransformName;

/// The header keys the writer computes itself; values of these in [`Sequence::header`] are ignored.
const MANAGED_KEYS: &[&str] = &[
    "ObjectType",
    "NDims",
    "DimSize",
    "Kinds",
    "ElementType",
    "ElementNumberOfChannels",
    "BinaryData",
    "BinaryDataByteOrderMSB",
    "ElementByteOrderMSB",
    "CompressedData",
    "CompressedDataSize",
    "HeaderSize",
    "ElementDataFile",
    "UltrasoundImageOrientation",
    "UltrasoundImageType",
];

/// Per-frame field names the writer produces from typed members.
const MANAGED_FRAME_FIELDS: &[&str] = &["Timestamp", "ImageStatus"];

/// IGSIO pads the lines that may be rewritten later to this many characters.
const PADDED_LINE_LENGTH: usize = 40;

/// Writes `seq` as IGSIO's `vtkIGSIOMetaImageSequenceIO` would: same key order (the custom fields
/// sorted as in IGSIO's field map), `Kinds = domain domain list`, padded `DimSize`/`Kinds`/
/// `CompressedDataSize`, `UltrasoundImageOrientation = MFA` (IGSIO's spelling of MF), per-frame fields
/// sorted with `ImageStatus` last, zlib data when `compress`. `.mha` keeps the data in the file;
/// `.mhd` writes it to `<name up to the first dot>.raw` (or `.zraw`) beside it, as IGSIO names it.
pub fn write_sequence(path: &Path, seq: &Sequence, compress: bool) -> Result<(), IoError> {
    let detached = match path.extension().and_then(|e| e.to_str()) {
        Some(e) if eq_ignore_case(e, "mha") => None,
        Some(e) if eq_ignore_case(e, "mhd") => {
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("sequence");
            let stem = name.split('.').next().unwrap_or(name);
            Some(format!("{stem}.{}", if compress { "zraw" } else { "raw" }))
        }
        _ => {
            return Err(IoError::BadSequence {
                path: path.to_path_buf(),
                problem: "a sequence is written as .mha or .mhd".to_string(),
            });
        }
    };
    validate_for_writing(path, seq)?;
    let header = sequence_header(seq, compress, detached.as_deref());
    let pixels = PixelWriter { seq };
    match detached {
        None => {
            let file = File::create(path).map_err(|e| os_error(path, e))?;
            let mut out = BufWriter::new(file);
            out.write_all(header.text.as_bytes())
                .map_err(|e| os_error(path, e))?;
            let compressed = pixels.write(&mut out, compress).map_err(|e| os_error(path, e))?;
            let mut file = out.into_inner().map_err(|e| os_error(path, e.into_error()))?;
            if let (Some(offset), Some(size)) = (header.compressed_size_offset, compressed) {
                file.seek(SeekFrom::Start(offset as u64))
                    .map_err(|e| os_error(path, e))?;
                file.write_all(compressed_size_line(size).as_bytes())
                    .map_err(|e| os_error(path, e))?;
            }
            file.sync_all().map_err(|e| os_error(path, e))?;
        }
        Some(data_name) => {
            let data_path = metaio::resolve_detached(path, &data_name);
            let file = File::create(&data_path).map_err(|e| os_error(&data_path, e))?;
            let mut out = BufWriter::new(file);
            let compressed = pixels
                .write(&mut out, compress)
                .map_err(|e| os_error(&data_path, e))?;
            out.flush().map_err(|e| os_error(&data_path, e))?;
            let mut text = header.text;
            if let (Some(offset), Some(size)) = (header.compressed_size_offset, compressed) {
                text.replace_range(offset..offset + PADDED_LINE_LENGTH, &compressed_size_line(size));
            }
            std::fs::write(path, text).map_err(|e| os_error(path, e))?;
        }
    }
    Ok(())
}

fn validate_for_writing(path: &Path, seq: &Sequence) -> Result<(), IoError> {
    let bad = |problem: String| IoError::BadSequence {
        path: path.to_path_buf(),
        problem,
    };
    if seq.frames.is_empty() {
        return Err(bad(
            "a sequence needs at least one frame (as in IGSIO)".to_string()
        ));
    }
    if seq.image_size.contains(&0) && seq.image_size != [0, 0] {
        return Err(bad(format!(
            "image size {:?} has an empty dimension",
            seq.image_size
        )));
    }
    if seq.orientation != UsImageOrientation::Mf && seq.frames.iter().any(|f| f.image.is_some()) {
        return Err(bad(format!(
            "images are in {} orientation; only MF (B-mode) sequences are written",
            seq.orientation.igsio_name()
        )));
    }
    let field_ok = |s: &str| !s.is_empty() && !s.contains(['=', '\n', '\r']) && s.trim() == s;
    for (k, v) in &seq.header {
        if !field_ok(k) || v.contains(['\n', '\r']) {
            return Err(bad(format!(
                "header field '{k}' cannot be written in a MetaImage header"
            )));
        }
    }
    for (i, f) in seq.frames.iter().enumerate() {
        if let Some(img) = &f.image
            && [img.width(), img.height()] != seq.image_size
        {
            return Err(bad(format!(
                "frame {i} is {}x{} but the sequence is {}x{}",
                img.width(),
                img.height(),
                seq.image_size[0],
                seq.image_size[1]
            )));
        }
        for (k, v) in &f.fields {
            let managed = MANAGED_FRAME_FIELDS.iter().any(|m| eq_ignore_case(m, k))
                || ends_with_ignore_case(k, "Transform") && TransformName::parse(&k[..k.len() - 9]).is_ok()
                || f.transforms
                    .iter()
                    .any(|t| eq_ignore_case(&format!("{}Status", t.field_name()), k));
            if !field_ok(k) || v.contains(['\n', '\r']) || managed {
                return Err(bad(format!(
                    "frame {i}: custom field '{k}' cannot be written (empty, contains '=' or a line break, or collides with a field the writer produces)"
                )));
            }
        }
        if f.transforms
            .iter()
            .any(|t| t.name.from.contains(['=', '\n', ' ']) || t.name.to.contains(['=', '\n', ' ']))
        {
            return Err(bad(format!(
                "frame {i}: a transform name contains '=', a space or a line break"
            )));
        }
    }
    Ok(())
}

struct SequenceHeader {
    text: String,
    /// Byte offset of the padded `CompressedDataSize` line, when compressed.
    compressed_size_offset: Option<usize>,
}

fn padded_value(prefix_values: &str, last: &str, key: &str) -> String {
    // IGSIO: pad so that "Key = <values> <last>" is 40 characters long.
    let used = prefix_values.len() + last.len() + key.len() + 3;
    let pad = PADDED_LINE_LENGTH.saturating_sub(used);
    format!("{prefix_values}{}{last}", " ".repeat(pad))
}

fn compressed_size_line(size: u64) -> String {
    let line = format!("CompressedDataSize = {size}");
    format!("{line:<PADDED_LINE_LENGTH$}")
}

fn sequence_header(seq: &Sequence, compress: bool, data_file: Option<&str>) -> SequenceHeader {
    let has_valid_image = seq.frames.iter().any(|f| f.image.is_some()) && seq.image_size != [0, 0];
    let n = seq.frames.len();
    let mut fields: BTreeMap<String, String> = BTreeMap::new();
    for (k, v) in &seq.header {
        if !MANAGED_KEYS.iter().any(|m| eq_ignore_case(m, k)) {
            fields.insert(k.clone(), v.clone());
        }
    }
    fields.insert("BinaryData".into(), "True".into());
    fields.insert("BinaryDataByteOrderMSB".into(), "False".into());
    fields.insert(
        "CompressedData".into(),
        if compress { "True" } else { "False" }.into(),
    );
    // DimSize/Kinds: "W H" then the frame count when there is more than one frame.
    let [w, h] = seq.image_size;
    let (prefix, last, kinds_prefix, last_kind) = if n > 1 {
        (format!("{w} {h} "), n.to_string(), "domain domain ", "list")
    } else {
        (format!("{w} "), h.to_string(), "domain ", "domain")
    };
    fields.insert("DimSize".into(), padded_value(&prefix, &last, "DimSize"));
    fields.insert("Kinds".into(), padded_value(kinds_prefix, last_kind, "Kinds"));
    fields.insert(
        "ElementType".into(),
        if has_valid_image { "MET_UCHAR" } else { "MET_OTHER" }.into(),
    );
    fields.insert("ElementNumberOfChannels".into(), "1".into());
    let (orientation, image_type) = if has_valid_image {
        (
            UsImageOrientation::Mf.igsio_name(),
            UsImageType::Brightness.igsio_name(),
        )
    } else {
        ("XX", "XX")
    };
    fields.insert("UltrasoundImageOrientation".into(), orientation.into());
    fields.insert("UltrasoundImageType".into(), image_type.into());
    let count = |fields: &BTreeMap<String, String>, key: &str| {
        fields.get(key).map(|v| v.split_ascii_whitespace().count())
    };
    if count(&fields, "TransformMatrix").is_none_or(|c| c / 3 != 3) {
        fields.insert("TransformMatrix".into(), "1 0 0 0 1 0 0 0 1".into());
    }
    if count(&fields, "Offset") != Some(3) {
        fields.insert("Offset".into(), "0 0 0".into());
    }
    if count(&fields, "CenterOfRotation") != Some(3) {
        fields.insert("CenterOfRotation".into(), "0 0 0".into());
    }
    if count(&fields, "ElementSpacing") != Some(3) {
        fields.insert("ElementSpacing".into(), "1 1 1".into());
    }
    fields
        .entry("AnatomicalOrientation".into())
        .or_insert_with(|| "RAI".into());
    if compress {
        // A placeholder, rewritten in place once the compressed size is known (as IGSIO does).
        fields.insert("CompressedDataSize".into(), String::new());
    }

    let mut text = String::from("ObjectType = Image\nNDims = 3\n");
    let mut compressed_size_offset = None;
    for (k, v) in &fields {
        if k == "CompressedDataSize" {
            compressed_size_offset = Some(text.len());
            text.push_str(&compressed_size_line(0));
            text.push('\n');
        } else {
            let _ = writeln!(text, "{k} = {v}");
        }
    }
    for (i, frame) in seq.frames.iter().enumerate() {
        let mut frame_fields: BTreeMap<String, String> = BTreeMap::new();
        for (k, v) in &frame.fields {
            frame_fields.insert(k.clone(), v.clone());
        }
        for t in &frame.transforms {
            // IGSIO's SetFrameTransform writes each number followed by a space.
            let mut m = String::new();
            for r in 0..4 {
                for c in 0..4 {
                    m.push_str(&format_f64(t.matrix[(r, c)]));
                    m.push(' ');
                }
            }
            frame_fields.insert(t.field_name(), m);
            if let Some(s) = t.status {
                frame_fields.insert(format!("{}Status", t.field_name()), s.as_str().to_string());
            }
        }
        if let Some(ts) = frame.timestamp_s {
            frame_fields.insert("Timestamp".into(), format_f64(ts));
        }
        for (k, v) in &frame_fields {
            let _ = writeln!(text, "Seq_Frame{i:04}_{k} = {v}");
        }
        let status = if frame.image.is_some() { "OK" } else { "INVALID" };
        let _ = writeln!(text, "Seq_Frame{i:04}_ImageStatus = {status}");
    }
    let _ = writeln!(text, "ElementDataFile = {}", data_file.unwrap_or("LOCAL"));
    SequenceHeader {
        text,
        compressed_size_offset,
    }
}

fn pixels_or<'a>(f: &'a SequenceFrame, blank: &'a [u8]) -> &'a [u8] {
    f.image.as_ref().map_or(blank, |i| i.pixels())
}

struct PixelWriter<'a> {
    seq: &'a Sequence,
}

impl PixelWriter<'_> {
    /// Writes every frame (zeros for frames without an image); returns the compressed size.
    fn write<W: Write>(&self, out: &mut W, compress: bool) -> std::io::Result<Option<u64>> {
        let [w, h] = self.seq.image_size;
        let frame_len = w as usize * h as usize;
        if frame_len == 0 {
            return Ok(compress.then_some(0));
        }
        let blank = vec![0u8; frame_len];
        if compress {
            let mut enc = ZlibWriter::new(out, Compression::default());
            for f in &self.seq.frames {
                enc.write_all(pixels_or(f, &blank))?;
            }
            let (_, written) = enc.finish()?;
            Ok(Some(written))
        } else {
            for f in &self.seq.frames {
                out.write_all(pixels_or(f, &blank))?;
            }
            Ok(None)
        }
    }
}
