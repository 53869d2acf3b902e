//! Content bodies on the wire: encoding every content type and decoding it with each size checked
//! against the body (IMAGE's own layout is in `image`), and the big-endian field helpers they share.

use nalgebra::Matrix4;

use super::image::{decode_image, encode_image};
use super::query::{QueryOrRts, decode_query};
use super::{
    Content, DataType, PositionContent, QueryKind, START_TDATA_BYTES, STATUS_HEADER_BYTES, StatusContent,
    StringContent, TDATA_ELEMENT_BYTES, TrackingElement, TrackingKind,
};
use crate::igtl::error::IgtlError;
use crate::igtl::header;

pub(super) fn put_f32s(out: &mut Vec<u8>, values: &[f32]) {
    for v in values {
        out.extend_from_slice(&v.to_be_bytes());
    }
}

fn put_fixed_name(out: &mut Vec<u8>, field: &str, name: &str, width: usize) -> Result<(), IgtlError> {
    if name.len() > width || name.as_bytes().contains(&0) {
        return Err(IgtlError::InvalidContent {
            reason: format!("{field} {name:?} must be at most {width} bytes without NUL"),
        });
    }
    out.extend_from_slice(name.as_bytes());
    out.resize(out.len() + (width - name.len()), 0);
    Ok(())
}

/// The 12 floats of a TRANSFORM / TDATA matrix, column by column.
fn matrix_floats(m: &Matrix4<f64>) -> Result<[f32; 12], IgtlError> {
    let last_row_ok = (m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]) == (0.0, 0.0, 0.0, 1.0);
    if !last_row_ok || m.iter().any(|v| !v.is_finite()) {
        return Err(IgtlError::InvalidContent {
            reason: "a TRANSFORM matrix must be finite and affine (last row 0 0 0 1)".into(),
        });
    }
    let mut f = [0f32; 12];
    for c in 0..4 {
        for r in 0..3 {
            f[c * 3 + r] = m[(r, c)] as f32;
        }
    }
    Ok(f)
}

fn matrix_from_floats(bytes: &[u8]) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    for c in 0..4 {
        for r in 0..3 {
            let at = (c * 3 + r) * 4;
            m[(r, c)] = f64::from(f32_at(bytes, at));
        }
    }
    m
}

pub(super) fn f32_at(bytes: &[u8], at: usize) -> f32 {
    f32::from_be_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
}

pub(super) fn u16_at(bytes: &[u8], at: usize) -> u16 {
    u16::from_be_bytes([bytes[at], bytes[at + 1]])
}

pub(super) fn encode_content(content: &Content, out: &mut Vec<u8>) -> Result<(), IgtlError> {
    match content {
        Content::Image(image) => encode_image(image, out),
        Content::Transform(m) => {
            put_f32s(out, &matrix_floats(m)?);
            Ok(())
        }
        Content::Position(p) => {
            put_f32s(out, &p.position_mm);
            put_f32s(out, &p.quaternion);
            Ok(())
        }
        Content::Status(s) => {
            out.extend_from_slice(&s.code.to_be_bytes());
            out.extend_from_slice(&s.subcode.to_be_bytes());
            put_fixed_name(out, "status error name", &s.error_name, 20)?;
            if s.message.as_bytes().contains(&0) {
                return Err(IgtlError::InvalidContent {
                    reason: "a STATUS message text cannot contain NUL".into(),
                });
            }
            out.extend_from_slice(s.message.as_bytes());
            out.push(0);
            Ok(())
        }
        Content::String(s) => {
            let bytes = header::encode_text(&s.text, s.encoding)
                .map_err(|reason| IgtlError::InvalidContent { reason })?;
            let length = u16::try_from(bytes.len()).map_err(|_| IgtlError::TooLarge {
                what: "STRING text".into(),
                size: bytes.len() as u64,
                limit: u64::from(u16::MAX),
            })?;
            out.extend_from_slice(&s.encoding.to_be_bytes());
            out.extend_from_slice(&length.to_be_bytes());
            out.extend_from_slice(&bytes);
            Ok(())
        }
        Content::TrackingData(elements) => {
            for e in elements {
                put_fixed_name(out, "TDATA tool name", &e.name, 20)?;
                out.push(e.kind.code());
                out.push(0);
                put_f32s(out, &matrix_floats(&e.matrix)?);
            }
            Ok(())
        }
        Content::Query(kind, data) => {
            if *kind != QueryKind::Get && !data.has_streaming_queries() {
                return Err(IgtlError::InvalidContent {
                    reason: format!("the protocol defines no {}{}", kind.prefix(), data.type_name()),
                });
            }
            Ok(())
        }
        Content::StartTrackingData {
            resolution_ms,
            coordinate_name,
        } => {
            out.extend_from_slice(&resolution_ms.to_be_bytes());
            put_fixed_name(out, "STT_TDATA coordinate name", coordinate_name, 32)
        }
        Content::Rts(data, status) => {
            if !data.has_streaming_queries() {
                return Err(IgtlError::InvalidContent {
                    reason: format!("the protocol defines no RTS_{}", data.type_name()),
                });
            }
            out.push(*status);
            Ok(())
        }
        Content::Other { body, .. } => {
            out.extend_from_slice(body);
            Ok(())
        }
        Content::Empty(_) => Ok(()),
    }
}

fn exact_len(bytes: &[u8], expected: usize, what: &str) -> Result<(), String> {
    if bytes.len() == expected {
        Ok(())
    } else {
        Err(format!(
            "{what} content must be {expected} bytes, got {}",
            bytes.len()
        ))
    }
}

fn fixed_name(bytes: &[u8], what: &str) -> Result<String, String> {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    std::str::from_utf8(&bytes[..end])
        .map(str::to_owned)
        .map_err(|_| format!("{what} is not UTF-8"))
}

pub(super) fn decode_content(type_name: &str, bytes: &[u8]) -> Result<Content, String> {
    if bytes.is_empty() {
        let empty = match type_name {
            "IMAGE" => Some(DataType::Image),
            "TRANSFORM" => Some(DataType::Transform),
            "POSITION" => Some(DataType::Position),
            "STATUS" => Some(DataType::Status),
            "STRING" => Some(DataType::String),
            _ => None,
        };
        if let Some(data) = empty {
            return Ok(Content::Empty(data));
        }
    }
    Ok(match type_name {
        "IMAGE" => Content::Image(decode_image(bytes)?),
        "TRANSFORM" => {
            exact_len(bytes, 48, "TRANSFORM")?;
            Content::Transform(matrix_from_floats(bytes))
        }
        "POSITION" => {
            let f = |i: usize| f32_at(bytes, i * 4);
            let position_mm = match bytes.len() {
                12 | 24 | 28 => [f(0), f(1), f(2)],
                n => return Err(format!("POSITION content must be 12, 24 or 28 bytes, got {n}")),
            };
            let quaternion = match bytes.len() {
                12 => [0.0, 0.0, 0.0, 1.0],
                // Three components: w is implied (non-negative), as the reference library computes it.
                24 => {
                    let (x, y, z) = (f(3), f(4), f(5));
                    [x, y, z, (1.0 - (x * x + y * y + z * z)).max(0.0).sqrt()]
                }
                _ => [f(3), f(4), f(5), f(6)],
            };
            Content::Position(PositionContent {
                position_mm,
                quaternion,
            })
        }
        "STATUS" => {
            if bytes.len() < STATUS_HEADER_BYTES {
                return Err(format!(
                    "STATUS content must be at least {STATUS_HEADER_BYTES} bytes, got {}",
                    bytes.len()
                ));
            }
            let mut sub = [0u8; 8];
            sub.copy_from_slice(&bytes[2..10]);
            let text = &bytes[STATUS_HEADER_BYTES..];
            let end = text.iter().position(|&b| b == 0).unwrap_or(text.len());
            Content::Status(StatusContent {
                code: u16_at(bytes, 0),
                subcode: i64::from_be_bytes(sub),
                error_name: fixed_name(&bytes[10..30], "STATUS error name")?,
                message: std::str::from_utf8(&text[..end])
                    .map_err(|_| "STATUS message is not UTF-8".to_owned())?
                    .to_owned(),
            })
        }
        "STRING" => {
            if bytes.len() < 4 {
                return Err(format!(
                    "STRING content must be at least 4 bytes, got {}",
                    bytes.len()
                ));
            }
            let encoding = u16_at(bytes, 0);
            let length = usize::from(u16_at(bytes, 2));
            exact_len(bytes, 4 + length, &format!("STRING of {length} bytes:"))?;
            Content::String(StringContent {
                encoding,
                text: header::decode_text(&bytes[4..], encoding, "STRING text")?,
            })
        }
        "TDATA" => {
            if !bytes.len().is_multiple_of(TDATA_ELEMENT_BYTES) {
                return Err(format!(
                    "TDATA content of {} bytes is not a whole number of {TDATA_ELEMENT_BYTES}-byte elements",
                    bytes.len()
                ));
            }
            let elements = bytes
                .chunks_exact(TDATA_ELEMENT_BYTES)
                .enumerate()
                .map(|(i, e)| {
                    Ok(TrackingElement {
                        name: fixed_name(&e[0..20], "TDATA tool name")?,
                        kind: TrackingKind::from_code(e[20])
                            .ok_or_else(|| format!("TDATA element {i} has unknown tool type {}", e[20]))?,
                        matrix: matrix_from_floats(&e[22..70]),
                    })
                })
                .collect::<Result<Vec<_>, String>>()?;
            Content::TrackingData(elements)
        }
        "STT_TDATA" => {
            // The STT_TDATA body is optional in practice; an empty one means "defaults".
            if bytes.is_empty() {
                Content::StartTrackingData {
                    resolution_ms: 0,
                    coordinate_name: String::new(),
                }
            } else {
                exact_len(bytes, START_TDATA_BYTES, "STT_TDATA")?;
                Content::StartTrackingData {
                    resolution_ms: u32::from_be_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]),
                    coordinate_name: fixed_name(&bytes[4..36], "STT_TDATA coordinate name")?,
                }
            }
        }
        other => match decode_query(other) {
            Some(QueryOrRts::Query(kind, data)) => {
                exact_len(bytes, 0, other)?;
                Content::Query(kind, data)
            }
            Some(QueryOrRts::Rts(data)) => {
                exact_len(bytes, 1, other)?;
                Content::Rts(data, bytes[0])
            }
            None => Content::Other {
                type_name: other.to_owned(),
                body: bytes.to_vec(),
            },
        },
    })
}
