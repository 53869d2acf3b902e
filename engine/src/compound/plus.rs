//! PLUS `VolumeReconstruction` element -> [`CompoundConfig`] + output geometry, refusing what the
//! engine does not implement (never silently ignoring it).

use super::GeometrySpec;
use super::config::{
    Accumulation, CompoundConfig, Compounding, ConfigError, DEFAULT_ACCUMULATION, FanMask,
    HoleFillingElement, Method, PixelMask, PlusOptimization,
};
use std::path::{Path, PathBuf};

use crate::geometry::VolumeGeometry;
use crate::io::{
    CompoundingMode, HoleFillingType, Interpolation, IoError, Optimization, PlusConfig,
    PlusHoleFillingElement, PlusReconstructionConfig, read_plus_config,
};

impl CompoundConfig {
    /// The configuration PLUS's `vtkIGSIOVolumeReconstructor` reads from `plus`.
    pub fn from_plus(plus: &PlusReconstructionConfig) -> Result<Self, ConfigError> {
        if plus.compounding_mode == CompoundingMode::ImportanceMask {
            return Err(ConfigError::Unsupported(
                "CompoundingMode=IMPORTANCE_MASK (importance-mask compounding is not implemented)".into(),
            ));
        }
        if plus.enable_fan_angles_auto_detect {
            return Err(ConfigError::Unsupported(
                "EnableFanAnglesAutoDetect=TRUE (per-frame fan angle detection is not implemented)".into(),
            ));
        }
        if let Some(u) = plus.unrecognized.first() {
            return Err(ConfigError::Unsupported(format!("unrecognised value {u:?}")));
        }
        let method = match plus.interpolation {
            Interpolation::NearestNeighbor => Method::Nearest,
            Interpolation::Linear => Method::Linear,
        };
        let compounding = match plus.compounding_mode {
            CompoundingMode::Mean => Compounding::Mean,
            CompoundingMode::Maximum => Compounding::Maximum,
            CompoundingMode::Latest | CompoundingMode::ImportanceMask => Compounding::Latest,
        };
        let optimization = match plus.optimization {
            Optimization::Full | Optimization::OpenCl => PlusOptimization::Full,
            Optimization::Partial => PlusOptimization::Partial,
            Optimization::None => PlusOptimization::None,
        };
        let clip_rectangle = match (plus.clip_rectangle_origin, plus.clip_rectangle_size) {
            (origin, Some(size)) => Some((origin.unwrap_or([0, 0]), size)),
            _ => None,
        };
        let fan = plus.fan_angles_deg.map(|angles_deg| FanMask {
            angles_deg,
            origin_px: plus.fan_origin_pixel.unwrap_or([0.0, 0.0]),
            radius_start_px: plus.fan_radius_start_pixel.unwrap_or(0.0),
            radius_stop_px: plus.fan_radius_stop_pixel.unwrap_or(500.0),
        });
        let hole_filling = if plus.fill_holes {
            plus.hole_filling
                .iter()
                .map(hole_filling_element)
                .collect::<Result<Vec<_>, _>>()?
        } else {
            Vec::new()
        };
        let config = Self {
            method,
            compounding,
            mask: PixelMask {
                clip_rectangle,
                fan,
                pixel_rejection_threshold: plus.pixel_rejection_threshold,
            },
            optimization,
            hole_filling,
            skip_interval: plus.skip_interval.max(1),
            // A PLUS config asks for PLUS's result: its ordered running mean.
            accumulation: Accumulation::Plus,
            ..Self::default()
        };
        config.validate()?;
        Ok(config)
    }
}

fn hole_filling_element(e: &PlusHoleFillingElement) -> Result<HoleFillingElement, ConfigError> {
    let size = u32::try_from(e.size).map_err(|_| ConfigError::Invalid {
        name: "Size",
        problem: format!("must be positive, got {}", e.size),
    })?;
    Ok(match e.kind {
        HoleFillingType::Stick => HoleFillingElement::Stick {
            length_limit: u32::try_from(e.stick_length_limit).map_err(|_| ConfigError::Invalid {
                name: "StickLengthLimit",
                problem: format!("must be positive, got {}", e.stick_length_limit),
            })?,
            sticks_to_use: u32::try_from(e.number_of_sticks_to_use).map_err(|_| ConfigError::Invalid {
                name: "NumberOfSticksToUse",
                problem: format!("must be positive, got {}", e.number_of_sticks_to_use),
            })?,
        },
        HoleFillingType::NearestNeighbor => HoleFillingElement::NearestNeighbor {
            size,
            min_known_ratio: e.minimum_known_voxels_ratio,
        },
        HoleFillingType::Gaussian => HoleFillingElement::Gaussian {
            size,
            stdev: e.stdev,
            min_known_ratio: e.minimum_known_voxels_ratio,
        },
        HoleFillingType::GaussianAccumulation => HoleFillingElement::GaussianAccumulation {
            size,
            stdev: e.stdev,
            min_known_ratio: e.minimum_known_voxels_ratio,
        },
        HoleFillingType::DistanceWeightInverse => HoleFillingElement::DistanceWeightInverse {
            size,
            min_known_ratio: e.minimum_known_voxels_ratio,
        },
    })
}

/// The output lattice PLUS's `VolumeReconstructor` tool uses: always the automatic extent from the
/// frames (it calls `SetOutputExtentFromFrameList`, overriding `OutputOrigin`/`OutputExtent`), unless
/// `use_config_box` asks for the config's box (as PLUS's live `VirtualVolumeReconstructor` does).
pub fn plus_geometry(
    plus: &PlusReconstructionConfig,
    use_config_box: bool,
) -> Result<GeometrySpec, ConfigError> {
    let spacing_mm = plus.output_spacing_mm.ok_or(ConfigError::Invalid {
        name: "OutputSpacing",
        problem: "is required".into(),
    })?;
    if use_config_box && let (Some(origin), Some(extent)) = (plus.output_origin_mm, plus.output_extent) {
        let dims = [
            extent[1] - extent[0] + 1,
            extent[3] - extent[2] + 1,
            extent[5] - extent[4] + 1,
        ];
        if dims.iter().any(|&d| d < 1) {
            return Err(ConfigError::Invalid {
                name: "OutputExtent",
                problem: format!("empty extent {extent:?}"),
            });
        }
        // Voxel (extent min) sits at origin + min * spacing.
        let o = nalgebra::Vector3::from_fn(|a, _| origin[a] + f64::from(extent[2 * a]) * spacing_mm[a]);
        let geometry = VolumeGeometry::new(o, spacing_mm.into(), dims.map(|d| d as u32)).map_err(|e| {
            ConfigError::Invalid {
                name: "OutputOrigin/OutputExtent/OutputSpacing",
                problem: e.to_string(),
            }
        })?;
        return Ok(GeometrySpec::Explicit(geometry));
    }
    Ok(GeometrySpec::Auto {
        spacing_mm,
        recompute_spacing_z: plus.recompute_output_spacing,
    })
}

/// Voxel spacing when neither an override nor a PLUS config gives one, mm (`marus compound`'s default).
pub const DEFAULT_SPACING_MM: f64 = 0.5;

/// The hole filling a bare "fill holes" switch asks for when the config lists no kernel: PLUS's
/// documented default element (`STICK`, `StickLengthLimit = 9`, `NumberOfSticksToUse = 1`).
pub const DEFAULT_HOLE_FILLING: HoleFillingElement = HoleFillingElement::Stick {
    length_limit: 9,
    sticks_to_use: 1,
};

/// What a user may override on top of a PLUS `VolumeReconstruction` element (the flags of
/// `marus compound --config`, the keyword arguments of Python's `marus.compound_plus`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReconstructionOverrides {
    /// Replaces `Interpolation`.
    pub method: Option<Method>,
    /// Replaces `CompoundingMode`.
    pub compounding: Option<Compounding>,
    /// Turns hole filling on; the config's kernels are used when it lists any, else
    /// [`DEFAULT_HOLE_FILLING`].
    pub fill_holes: bool,
    /// Isotropic spacing replacing `OutputSpacing` (and `RecomputeOutputSpacing`), mm.
    pub spacing_mm: Option<f64>,
    /// How MEAN accumulates; `None`: PLUS's ordered mean when a PLUS config is given (its result is
    /// then PLUS's), else [`DEFAULT_ACCUMULATION`].
    pub accumulation: Option<Accumulation>,
}

/// The compounding parameters and output-geometry rule of a PLUS reconstruction element (or the
/// defaults without one) with `overrides` applied, each overriding its PLUS counterpart. This is the
/// one rule shared by `marus compound`, `marus live` and Python's `compound_plus`, so that they
/// agree voxel for voxel.
pub fn plus_reconstruction(
    plus: Option<&PlusReconstructionConfig>,
    overrides: &ReconstructionOverrides,
) -> Result<(CompoundConfig, GeometrySpec), ConfigError> {
    let mut config = match plus {
        Some(r) => CompoundConfig::from_plus(r)?,
        None => CompoundConfig::default(),
    };
    if let Some(method) = overrides.method {
        config.method = method;
    }
    if let Some(compounding) = overrides.compounding {
        config.compounding = compounding;
    }
    config.accumulation = overrides.accumulation.unwrap_or(if plus.is_some() {
        Accumulation::Plus
    } else {
        DEFAULT_ACCUMULATION
    });
    if overrides.fill_holes && config.hole_filling.is_empty() {
        config.hole_filling = vec![DEFAULT_HOLE_FILLING];
    }
    config.validate()?;
    let spec = match (plus, overrides.spacing_mm) {
        (_, Some(s)) => GeometrySpec::Auto {
            spacing_mm: [s; 3],
            recompute_spacing_z: false,
        },
        (Some(r), None) => plus_geometry(r, false)?,
        (None, None) => GeometrySpec::Auto {
            spacing_mm: [DEFAULT_SPACING_MM; 3],
            recompute_spacing_z: false,
        },
    };
    Ok((config, spec))
}

/// A reconstruction set up from a PLUS config file (or from the defaults without one): the file
/// itself, whose transforms place the frames, and the parameters with the overrides applied.
#[derive(Debug, Clone)]
pub struct PlusFileReconstruction {
    /// The config file read; `None` without one.
    pub plus: Option<PlusConfig>,
    /// The compounding parameters.
    pub config: CompoundConfig,
    /// The output geometry rule.
    pub spec: GeometrySpec,
}

/// Why a PLUS config file gave no reconstruction.
#[derive(Debug, thiserror::Error)]
pub enum ReconstructionFileError {
    /// The file could not be read or parsed.
    #[error("reading config {}", path.display())]
    Read {
        /// The config file.
        path: PathBuf,
        /// What went wrong (boxed: the reading error is large, and errors are the rare path).
        #[source]
        source: Box<IoError>,
    },
    /// The file has no `VolumeReconstruction` element to compound with.
    #[error("{}: no VolumeReconstruction element", path.display())]
    NoReconstruction {
        /// The config file.
        path: PathBuf,
    },
    /// Its element (with the overrides) asks for something the engine refuses.
    #[error("config {}", path.display())]
    Config {
        /// The config file.
        path: PathBuf,
        /// What is refused.
        #[source]
        source: ConfigError,
    },
    /// The overrides alone (no config file) are refused.
    #[error(transparent)]
    Overrides(#[from] ConfigError),
}

/// Reads `config_path` (if given) and applies [`plus_reconstruction`]: the one way `marus compound
/// --config`, studies and Python's `compound_plus` go from a file to a reconstruction.
pub fn reconstruction_from_file(
    config_path: Option<&Path>,
    overrides: &ReconstructionOverrides,
) -> Result<PlusFileReconstruction, ReconstructionFileError> {
    let Some(path) = config_path else {
        let (config, spec) = plus_reconstruction(None, overrides)?;
        return Ok(PlusFileReconstruction {
            plus: None,
            config,
            spec,
        });
    };
    let plus = read_plus_config(path).map_err(|source| ReconstructionFileError::Read {
        path: path.to_path_buf(),
        source: Box::new(source),
    })?;
    let Some(reconstruction) = plus.reconstruction.as_ref() else {
        return Err(ReconstructionFileError::NoReconstruction {
            path: path.to_path_buf(),
        });
    };
    let (config, spec) = plus_reconstruction(Some(reconstruction), overrides).map_err(|source| {
        ReconstructionFileError::Config {
            path: path.to_path_buf(),
            source,
        }
    })?;
    Ok(PlusFileReconstruction {
        plus: Some(plus),
        config,
        spec,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrides_replace_their_plus_counterparts_and_defaults_fill_the_rest() {
        let xml = br#"<PlusConfiguration version="2.1">
  <VolumeReconstruction OutputSpacing="0.8 0.8 0.8" Interpolation="NEAREST_NEIGHBOR" CompoundingMode="MEAN" />
</PlusConfiguration>"#;
        let parsed = crate::io::parse_plus_config_from_bytes(
            xml,
            std::path::Path::new("test.xml"),
            &crate::io::ReadLimits::default(),
        )
        .unwrap();
        let plus = parsed.reconstruction.unwrap();
        let (config, spec) = plus_reconstruction(Some(&plus), &ReconstructionOverrides::default()).unwrap();
        assert_eq!(config, CompoundConfig::from_plus(&plus).unwrap());
        assert_eq!(
            spec,
            GeometrySpec::Auto {
                spacing_mm: [0.8; 3],
                recompute_spacing_z: false
            }
        );
        let overrides = ReconstructionOverrides {
            method: Some(Method::Linear),
            compounding: Some(Compounding::Maximum),
            fill_holes: true,
            spacing_mm: Some(1.5),
            accumulation: None,
        };
        let (config, spec) = plus_reconstruction(Some(&plus), &overrides).unwrap();
        assert_eq!(
            config.accumulation,
            Accumulation::Plus,
            "a PLUS config gives PLUS's mean"
        );
        assert_eq!(
            (config.method, config.compounding, config.hole_filling),
            (Method::Linear, Compounding::Maximum, vec![DEFAULT_HOLE_FILLING])
        );
        assert_eq!(
            spec,
            GeometrySpec::Auto {
                spacing_mm: [1.5; 3],
                recompute_spacing_z: false
            }
        );
        let (config, spec) = plus_reconstruction(None, &ReconstructionOverrides::default()).unwrap();
        assert_eq!(config, CompoundConfig::default());
        assert_eq!(
            spec,
            GeometrySpec::Auto {
                spacing_mm: [DEFAULT_SPACING_MM; 3],
                recompute_spacing_z: false
            }
        );
        let vnn_max = ReconstructionOverrides {
            method: Some(Method::VoxelNearest),
            compounding: Some(Compounding::Maximum),
            ..ReconstructionOverrides::default()
        };
        assert!(plus_reconstruction(None, &vnn_max).is_err());
    }

    /// A config file gives the element's reconstruction with the file kept for its transforms; a file
    /// that is missing, has no reconstruction element, or asks for what the engine refuses names
    /// itself and the problem.
    #[test]
    fn a_config_file_gives_its_reconstruction_or_names_its_problem() {
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, body: &str| {
            let path = dir.path().join(name);
            std::fs::write(&path, body).unwrap();
            path
        };
        let good = write(
            "good.xml",
            r#"<PlusConfiguration version="2.1">
  <VolumeReconstruction OutputSpacing="0.8 0.8 0.8" Interpolation="LINEAR" CompoundingMode="MAXIMUM" />
</PlusConfiguration>"#,
        );
        let read = reconstruction_from_file(Some(&good), &ReconstructionOverrides::default()).unwrap();
        assert!(read.plus.is_some());
        assert_eq!(
            (read.config.method, read.config.compounding),
            (Method::Linear, Compounding::Maximum)
        );
        let bare = reconstruction_from_file(None, &ReconstructionOverrides::default()).unwrap();
        assert!(bare.plus.is_none());
        assert_eq!(bare.config, CompoundConfig::default());

        let missing = dir.path().join("missing.xml");
        let error =
            reconstruction_from_file(Some(&missing), &ReconstructionOverrides::default()).unwrap_err();
        assert!(
            matches!(error, ReconstructionFileError::Read { .. })
                && error.to_string().contains("missing.xml"),
            "{error}"
        );
        let no_element = write(
            "devices.xml",
            r#"<PlusConfiguration version="2.1"><DataCollection /></PlusConfiguration>"#,
        );
        let error =
            reconstruction_from_file(Some(&no_element), &ReconstructionOverrides::default()).unwrap_err();
        assert!(
            error
                .to_string()
                .contains("devices.xml: no VolumeReconstruction element"),
            "{error}"
        );
        let importance = write(
            "importance.xml",
            r#"<PlusConfiguration version="2.1">
  <VolumeReconstruction OutputSpacing="0.8 0.8 0.8" CompoundingMode="IMPORTANCE_MASK" />
</PlusConfiguration>"#,
        );
        let error =
            reconstruction_from_file(Some(&importance), &ReconstructionOverrides::default()).unwrap_err();
        let cause = std::error::Error::source(&error)
            .map(ToString::to_string)
            .unwrap_or_default();
        assert!(
            error.to_string().contains("importance.xml") && cause.contains("IMPORTANCE_MASK"),
            "{error}: {cause}"
        );
    }
}
