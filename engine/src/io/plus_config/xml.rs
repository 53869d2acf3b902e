//! A small DOM over quick-xml: the whole configuration as nested elements with their attributes, read
//! within the nesting-depth limit. Text between tags is not kept: PLUS's configurations hold every
//! value in attributes.

use std::path::Path;

use quick_xml::XmlVersion;
use quick_xml::events::{BytesStart, Event};

use crate::io::ReadLimits;
use crate::io::error::IoError;

#[derive(Debug, Clone, PartialEq)]
pub(super) struct XmlElement {
    pub(super) name: String,
    pub(super) attributes: Vec<(String, String)>,
    pub(super) children: Vec<XmlElement>,
}

impl XmlElement {
    pub(super) fn attribute(&self, name: &str) -> Option<&str> {
        self.attributes
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }

    /// Depth-first, document order.
    pub(super) fn find(&self, name: &str) -> Option<&XmlElement> {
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

    pub(super) fn count(&self, name: &str) -> usize {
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

pub(super) fn parse_xml(bytes: &[u8], path: &Path, limits: &ReadLimits) -> Result<XmlElement, IoError> {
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
