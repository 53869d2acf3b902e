//! PLUS transform names and the transform repository (`vtkIGSIOTransformRepository` semantics).
//!
//! ```text
//!   Image --ImageToProbe (config)--> Probe --ProbeToTracker (frame)--> Tracker <--ReferenceToTracker (frame)-- Reference
//!   query ImageToReference = inverse(ReferenceToTracker) * ProbeToTracker * ImageToProbe
//! ```
//!
//! A PLUS name `AToB` is the matrix that maps points in A to B, i.e. marus `b_from_a`; the repository
//! keeps PLUS's names (they are what files and configs say) and hands out `b_from_a` matrices.
//! As in IGSIO, the graph is a forest: adding a transform between frames that are already connected
//! is refused, so every query has at most one path.

use std::collections::BTreeMap;

use nalgebra::Matrix4;

use crate::frame::pose_is_usable;

/// A PLUS transform name `<From>To<To>`.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TransformName {
    /// Source coordinate frame (first letter upper case).
    pub from: String,
    /// Target coordinate frame (first letter upper case).
    pub to: String,
}

impl TransformName {
    /// A name from two coordinate frames, capitalised as IGSIO does.
    pub fn new(from: &str, to: &str) -> Self {
        Self {
            from: capitalize(from),
            to: capitalize(to),
        }
    }

    /// Parses `<From>To<To>` (optionally followed by `Transform...`) like
    /// `igsioTransformName::SetTransformName`: the split is at the only "To" followed by a character
    /// that is not a lower-case letter, so `TestToolToTracker` is `TestTool` -> `Tracker`.
    pub fn parse(name: &str) -> Result<Self, TransformError> {
        let bytes = name.as_bytes();
        let mut matches = Vec::new();
        let mut i = 0;
        while i + 2 < bytes.len() {
            if &bytes[i..i + 2] == b"To" {
                // IGSIO tests toupper(c) == c, which holds for everything but lower-case letters.
                if !bytes[i + 2].is_ascii_lowercase() {
                    matches.push(i);
                }
                i += 2;
            } else {
                i += 1;
            }
        }
        let invalid = |problem: &str| TransformError::InvalidName {
            name: name.to_string(),
            problem: problem.to_string(),
        };
        let [pos] = matches[..] else {
            return Err(invalid(&format!(
                "{} 'To' followed by an upper-case letter, exactly one allowed",
                matches.len()
            )));
        };
        if pos == 0 {
            return Err(invalid("no coordinate frame before 'To'"));
        }
        let from = &name[..pos];
        let rest = &name[pos + 2..];
        let to = rest.find("Transform").map_or(rest, |t| &rest[..t]);
        if to.is_empty() {
            return Err(invalid("no coordinate frame after 'To'"));
        }
        Ok(Self::new(from, to))
    }

    /// The inverse name (`BToA`).
    #[must_use]
    pub fn inverse(&self) -> Self {
        Self {
            from: self.to.clone(),
            to: self.from.clone(),
        }
    }
}

impl std::fmt::Display for TransformName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}To{}", self.from, self.to)
    }
}

fn capitalize(s: &str) -> String {
    let mut c = s.chars();
    match c.next() {
        Some(first) => first.to_ascii_uppercase().to_string() + c.as_str(),
        None => String::new(),
    }
}

/// A tracker tool status (`ToolStatus` in IGSIO), in IGSIO's enum order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ToolStatus {
    /// `UNKNOWN` (also what PLUS makes of a status string it does not know).
    Unknown,
    /// `OK`: the only valid status.
    Ok,
    /// `MISSING`.
    Missing,
    /// `OUT_OF_VIEW`.
    OutOfView,
    /// `OUT_OF_VOLUME`.
    OutOfVolume,
    /// `SWITCH1_IS_ON`.
    Switch1IsOn,
    /// `SWITCH2_IS_ON`.
    Switch2IsOn,
    /// `SWITCH3_IS_ON`.
    Switch3IsOn,
    /// `REQ_TIMEOUT`.
    ReqTimeout,
    /// `INVALID`.
    Invalid,
    /// `PATH_NOT_FOUND`.
    PathNotFound,
}

impl ToolStatus {
    /// Parses like `igsioCommon::ConvertStringToToolStatus` (case-insensitive; unknown -> `Unknown`).
    pub fn parse(s: &str) -> Self {
        match s.trim().to_ascii_uppercase().as_str() {
            "OK" => ToolStatus::Ok,
            "MISSING" => ToolStatus::Missing,
            "OUT_OF_VIEW" => ToolStatus::OutOfView,
            "OUT_OF_VOLUME" => ToolStatus::OutOfVolume,
            "SWITCH1_IS_ON" => ToolStatus::Switch1IsOn,
            "SWITCH2_IS_ON" => ToolStatus::Switch2IsOn,
            "SWITCH3_IS_ON" => ToolStatus::Switch3IsOn,
            "REQ_TIMEOUT" => ToolStatus::ReqTimeout,
            "INVALID" => ToolStatus::Invalid,
            "PATH_NOT_FOUND" => ToolStatus::PathNotFound,
            _ => ToolStatus::Unknown,
        }
    }

    /// The string PLUS writes.
    pub fn as_str(self) -> &'static str {
        match self {
            ToolStatus::Unknown => "UNKNOWN",
            ToolStatus::Ok => "OK",
            ToolStatus::Missing => "MISSING",
            ToolStatus::OutOfView => "OUT_OF_VIEW",
            ToolStatus::OutOfVolume => "OUT_OF_VOLUME",
            ToolStatus::Switch1IsOn => "SWITCH1_IS_ON",
            ToolStatus::Switch2IsOn => "SWITCH2_IS_ON",
            ToolStatus::Switch3IsOn => "SWITCH3_IS_ON",
            ToolStatus::ReqTimeout => "REQ_TIMEOUT",
            ToolStatus::Invalid => "INVALID",
            ToolStatus::PathNotFound => "PATH_NOT_FOUND",
        }
    }

    /// Only `OK` is valid.
    pub fn is_ok(self) -> bool {
        self == ToolStatus::Ok
    }

    /// Combines the statuses of a chain: OK only if every link is OK; otherwise the highest non-OK
    /// status in IGSIO's enum order (IGSIO takes the plain maximum, which lets `UNKNOWN` pass as OK).
    fn combine(self, other: ToolStatus) -> ToolStatus {
        match (self, other) {
            (ToolStatus::Ok, s) | (s, ToolStatus::Ok) => s,
            (a, b) => a.max(b),
        }
    }
}

/// Why the repository refused a transform or a query.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TransformError {
    /// A name that is not `<From>To<To>`.
    #[error("invalid transform name '{name}': {problem}")]
    InvalidName {
        /// The name.
        name: String,
        /// Why.
        problem: String,
    },
    /// `AToA`.
    #[error("a transform from {0} to itself is not allowed")]
    ToItself(String),
    /// The inverse is already stored as an original transform.
    #[error("{name} cannot be set: its inverse {} is already defined", name.inverse())]
    InverseExists {
        /// The transform being set.
        name: TransformName,
    },
    /// The two frames are already connected through other transforms.
    #[error(
        "{name} cannot be set: {} and {} are already connected through {path} (a second path would be ambiguous)",
        name.from,
        name.to
    )]
    WouldCreateCycle {
        /// The transform being set.
        name: TransformName,
        /// The existing path.
        path: String,
    },
    /// No chain of transforms connects the two frames.
    #[error("no transform path from {from} to {to}; available transforms (and their inverses): {available}")]
    NoPath {
        /// Source frame.
        from: String,
        /// Target frame.
        to: String,
        /// The original transforms in the repository, with validity.
        available: String,
    },
    /// A link that must be inverted is singular.
    #[error("{name} is singular and cannot be inverted")]
    Singular {
        /// The link.
        name: TransformName,
    },
}

/// Where a stored transform came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TransformOrigin {
    /// `CoordinateDefinitions` of a PLUS config (persistent calibration).
    Config,
    /// A per-frame field of a sequence.
    Frame,
    /// Set through the API.
    Api,
}

/// One original transform of the repository.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredTransform {
    /// `to_from_from` in marus terms (PLUS `FromToTo`).
    pub matrix: Matrix4<f64>,
    /// Its status.
    pub status: ToolStatus,
    /// Whether PLUS would save it back to the config.
    pub persistent: bool,
    /// Calibration error from the config, if given.
    pub error: Option<f64>,
    /// Calibration date from the config, if given.
    pub date: Option<String>,
    /// Where it came from.
    pub origin: TransformOrigin,
}

/// One step of a resolved chain.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChainLink {
    /// The stored (original) transform used.
    pub name: TransformName,
    /// Whether it was used inverted.
    pub inverted: bool,
}

/// The answer to a query: the composed matrix, its status and the chain that produced it.
#[derive(Debug, Clone, PartialEq)]
pub struct ComposedTransform {
    /// `to_from_from` (PLUS `FromToTo`). `None` when a link of the chain could not be inverted and
    /// the chain is invalid anyway (a singular link with an OK status is an error instead).
    pub matrix: Option<Matrix4<f64>>,
    /// OK only when every link is OK.
    pub status: ToolStatus,
    /// The links, in the order they are applied to a point (first = nearest to `from`).
    pub chain: Vec<ChainLink>,
}

/// The transform graph of PLUS: original transforms by name; inverses and chains are computed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TransformRepository {
    originals: BTreeMap<TransformName, StoredTransform>,
}

impl TransformRepository {
    /// An empty repository.
    pub fn new() -> Self {
        Self::default()
    }

    /// The original transforms.
    pub fn transforms(&self) -> impl Iterator<Item = (&TransformName, &StoredTransform)> {
        self.originals.iter()
    }

    /// Sets (or updates) an original transform, with IGSIO's `SetTransform` rules: updating an
    /// existing original is allowed, setting a transform whose inverse is stored is not, and
    /// neither is connecting two frames that are already connected.
    pub fn set_transform(
        &mut self,
        name: &TransformName,
        matrix: Matrix4<f64>,
        status: ToolStatus,
        origin: TransformOrigin,
    ) -> Result<(), TransformError> {
        if name.from.is_empty() || name.to.is_empty() {
            return Err(TransformError::InvalidName {
                name: name.to_string(),
                problem: "empty coordinate frame name".to_string(),
            });
        }
        if name.from == name.to {
            return Err(TransformError::ToItself(name.from.clone()));
        }
        if let Some(existing) = self.originals.get_mut(name) {
            existing.matrix = matrix;
            existing.status = status;
            existing.origin = origin;
            return Ok(());
        }
        if self.originals.contains_key(&name.inverse()) {
            return Err(TransformError::InverseExists { name: name.clone() });
        }
        if let Some(chain) = self.find_path(&name.from, &name.to) {
            return Err(TransformError::WouldCreateCycle {
                name: name.clone(),
                path: describe_chain(&chain),
            });
        }
        self.originals.insert(
            name.clone(),
            StoredTransform {
                matrix,
                status,
                persistent: origin == TransformOrigin::Config,
                error: None,
                date: None,
                origin,
            },
        );
        Ok(())
    }

    /// Mutable access to a stored original (to set persistence, error, date).
    pub fn stored_mut(&mut self, name: &TransformName) -> Option<&mut StoredTransform> {
        self.originals.get_mut(name)
    }

    /// The stored original transform of that exact name.
    pub fn stored(&self, name: &TransformName) -> Option<&StoredTransform> {
        self.originals.get(name)
    }

    /// Resolves `name` through the graph, inverting links as needed.
    pub fn get_transform(&self, name: &TransformName) -> Result<ComposedTransform, TransformError> {
        if name.from == name.to {
            return Ok(ComposedTransform {
                matrix: Some(Matrix4::identity()),
                status: ToolStatus::Ok,
                chain: Vec::new(),
            });
        }
        let Some(chain) = self.find_path(&name.from, &name.to) else {
            return Err(TransformError::NoPath {
                from: name.from.clone(),
                to: name.to.clone(),
                available: self.describe_available(),
            });
        };
        let mut matrix = Some(Matrix4::identity());
        let mut status = ToolStatus::Ok;
        for link in &chain {
            let stored = &self.originals[&link.name];
            status = status.combine(stored.status);
            let step = if link.inverted {
                let inv = stored
                    .matrix
                    .try_inverse()
                    .filter(|m| m.iter().all(|v| v.is_finite()));
                if inv.is_none() && stored.status.is_ok() {
                    return Err(TransformError::Singular {
                        name: link.name.clone(),
                    });
                }
                inv
            } else {
                Some(stored.matrix)
            };
            matrix = matrix.zip(step).map(|(m, s)| s * m);
        }
        Ok(ComposedTransform {
            matrix,
            status,
            chain,
        })
    }

    /// Breadth-first search over the forest (each original usable both ways).
    fn find_path(&self, from: &str, to: &str) -> Option<Vec<ChainLink>> {
        let mut previous: BTreeMap<&str, (&str, ChainLink)> = BTreeMap::new();
        let mut queue = std::collections::VecDeque::from([from]);
        let mut seen = std::collections::BTreeSet::from([from]);
        while let Some(frame) = queue.pop_front() {
            if frame == to {
                let mut chain = Vec::new();
                let mut at = to;
                while at != from {
                    let (prev, link) = previous.remove(at)?;
                    chain.push(link);
                    at = prev;
                }
                chain.reverse();
                return Some(chain);
            }
            for name in self.originals.keys() {
                let (next, inverted) = if name.from == frame {
                    (name.to.as_str(), false)
                } else if name.to == frame {
                    (name.from.as_str(), true)
                } else {
                    continue;
                };
                if seen.insert(next) {
                    previous.insert(
                        next,
                        (
                            frame,
                            ChainLink {
                                name: name.clone(),
                                inverted,
                            },
                        ),
                    );
                    queue.push_back(next);
                }
            }
        }
        None
    }

    fn describe_available(&self) -> String {
        if self.originals.is_empty() {
            return "none".to_string();
        }
        self.originals
            .iter()
            .map(|(n, t)| {
                format!(
                    "{n} ({}, {})",
                    if t.status.is_ok() { "valid" } else { "invalid" },
                    if t.persistent {
                        "persistent"
                    } else {
                        "non-persistent"
                    }
                )
            })
            .collect::<Vec<_>>()
            .join(", ")
    }
}

fn describe_chain(chain: &[ChainLink]) -> String {
    chain
        .iter()
        .map(|l| {
            if l.inverted {
                format!("inverse({})", l.name)
            } else {
                l.name.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join(" -> ")
}

/// Whether a matrix can be used as a pose (finite, affine, invertible).
pub(crate) fn matrix_is_usable(m: &Matrix4<f64>) -> bool {
    pose_is_usable(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::{Rotation3, Translation3};

    fn rigid(rx: f64, ry: f64, rz: f64, t: [f64; 3]) -> Matrix4<f64> {
        Translation3::new(t[0], t[1], t[2]).to_homogeneous()
            * Rotation3::from_euler_angles(rx, ry, rz).to_homogeneous()
    }

    #[test]
    fn names_parse_like_igsio() {
        let n = TransformName::parse("ProbeToTrackerTransform").unwrap();
        assert_eq!((n.from.as_str(), n.to.as_str()), ("Probe", "Tracker"));
        let n = TransformName::parse("TestToolToTracker").unwrap();
        assert_eq!((n.from.as_str(), n.to.as_str()), ("TestTool", "Tracker"));
        let n = TransformName::parse("imageToReference").unwrap();
        assert_eq!(n.to_string(), "ImageToReference");
        assert!(TransformName::parse("ToTracker").is_err());
        assert!(TransformName::parse("ProbeTo").is_err());
        assert!(TransformName::parse("AToBToC").is_err());
        assert!(TransformName::parse("Stylus").is_err());
    }

    #[test]
    fn chains_invert_links_and_combine_statuses() {
        let image_to_probe = rigid(0.1, 0.2, 0.3, [1.0, 2.0, 3.0]) * Matrix4::new_scaling(0.08);
        let probe_to_tracker = rigid(-0.4, 0.5, 0.1, [100.0, -50.0, 20.0]);
        let reference_to_tracker = rigid(0.3, -0.1, 0.7, [260.0, 90.0, 3.0]);
        let mut repo = TransformRepository::new();
        let name = |s: &str| TransformName::parse(s).unwrap();
        repo.set_transform(
            &name("ImageToProbe"),
            image_to_probe,
            ToolStatus::Ok,
            TransformOrigin::Config,
        )
        .unwrap();
        repo.set_transform(
            &name("ProbeToTracker"),
            probe_to_tracker,
            ToolStatus::Ok,
            TransformOrigin::Frame,
        )
        .unwrap();
        repo.set_transform(
            &name("ReferenceToTracker"),
            reference_to_tracker,
            ToolStatus::Ok,
            TransformOrigin::Frame,
        )
        .unwrap();
        let got = repo.get_transform(&name("ImageToReference")).unwrap();
        let expected = reference_to_tracker.try_inverse().unwrap() * probe_to_tracker * image_to_probe;
        assert_relative_eq!(got.matrix.unwrap(), expected, epsilon = 1e-12);
        assert_eq!(got.status, ToolStatus::Ok);
        assert_eq!(got.chain.len(), 3);
        assert!(got.chain[2].inverted);

        // Reverse query: the inverse.
        let back = repo.get_transform(&name("ReferenceToImage")).unwrap();
        assert_relative_eq!(
            back.matrix.unwrap() * expected,
            Matrix4::identity(),
            epsilon = 1e-9
        );

        // One invalid link invalidates the chain.
        repo.set_transform(
            &name("ReferenceToTracker"),
            reference_to_tracker,
            ToolStatus::Missing,
            TransformOrigin::Frame,
        )
        .unwrap();
        assert_eq!(
            repo.get_transform(&name("ImageToReference")).unwrap().status,
            ToolStatus::Missing
        );
        assert_eq!(ToolStatus::Unknown.combine(ToolStatus::Ok), ToolStatus::Unknown);

        // Inverse already stored, cycles, self transforms, missing paths.
        let err = repo
            .set_transform(
                &name("TrackerToProbe"),
                probe_to_tracker,
                ToolStatus::Ok,
                TransformOrigin::Api,
            )
            .unwrap_err();
        assert!(matches!(err, TransformError::InverseExists { .. }));
        let err = repo
            .set_transform(
                &name("ImageToTracker"),
                probe_to_tracker,
                ToolStatus::Ok,
                TransformOrigin::Api,
            )
            .unwrap_err();
        assert!(matches!(err, TransformError::WouldCreateCycle { .. }), "{err}");
        assert!(matches!(
            repo.set_transform(
                &name("AToA"),
                Matrix4::identity(),
                ToolStatus::Ok,
                TransformOrigin::Api
            ),
            Err(TransformError::ToItself(_))
        ));
        let err = repo.get_transform(&name("ImageToStylus")).unwrap_err();
        assert!(matches!(err, TransformError::NoPath { .. }));
        assert!(
            err.to_string().contains("ProbeToTracker (valid, non-persistent)"),
            "{err}"
        );
    }
}
