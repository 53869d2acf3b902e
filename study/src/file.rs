//! The study file (`STUDY.toml`): the inputs, the grid of settings, the references; read, checked and
//! expanded into jobs.
//!
//! ```toml
//! output = "study-out"                 # the results folder, relative to this file
//!
//! [[input]]
//! paths = ["recordings/*.igs.mha", "sweeps/*"]   # globs relative to this file; a folder: its recording.igs.mha
//! config = "PlusConfig.xml"            # optional: PLUS CoordinateDefinitions + VolumeReconstruction
//! image_to_reference = "ImageToReference"        # optional
//! reference = "references/{name}.mha"  # optional: a reference volume per input ({name}: the input's name)
//!
//! [settings]                           # each key a list; absent: the config's (or marus compound's) default
//! method = ["pnn", "linear"]           # pnn | linear | vnn
//! compounding = ["mean"]               # mean | max | latest
//! accumulation = ["order-free", "plus"]
//! spacing_mm = [0.5, 1.0]
//! fill_holes = [false, true]           # false: as the config says; true: hole filling on
//! backend = ["cpu"]                    # auto | gpu | cpu
//!
//! [reference_setting]                  # optional: every setting of an input compared with this one's volume
//! method = "pnn"
//! spacing_mm = 0.5
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use sha2::{Digest, Sha256};

use marus_engine::compound::{Accumulation, BackendChoice, Compounding, Method};

use super::job::{Job, Reference, Setting};

/// Why a study could not be read or expanded.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// The file could not be read.
    #[error("study {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
    /// The file is not valid TOML or does not follow the schema.
    #[error("study {path}: {problem}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong, naming the key.
        problem: String,
    },
    /// An input could not be hashed (its key needs its content).
    #[error("study input {path}: {source}")]
    Input {
        /// The file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
}

/// One `[[input]]` table.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputSpec {
    /// Globs of sequences (`.igs.mha`, `.mha`, `.mhd`) or sweep folders, relative to the study file.
    pub paths: Vec<String>,
    /// PLUS configuration of these inputs.
    pub config: Option<PathBuf>,
    /// Name of the image-to-reference transform (default `ImageToReference`).
    pub image_to_reference: Option<String>,
    /// A reference volume per input: a path relative to the study file in which `{name}` stands for
    /// the input's name (its file name without `.igs.mha` / `.mha`, or its sweep folder's name).
    pub reference: Option<String>,
}

/// The `[settings]` table: each key a list of values; the jobs are every combination.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SettingsGrid {
    /// `pnn`, `linear`, `vnn`.
    pub method: Option<Vec<Method>>,
    /// `mean`, `max`, `latest`.
    pub compounding: Option<Vec<Compounding>>,
    /// `plus`, `order-free`.
    pub accumulation: Option<Vec<Accumulation>>,
    /// Isotropic voxel spacing, mm.
    pub spacing_mm: Option<Vec<f64>>,
    /// Hole filling on (`true`) or as the config says (`false`).
    pub fill_holes: Option<Vec<bool>>,
    /// `auto`, `gpu`, `cpu`.
    pub backend: Option<Vec<BackendChoice>>,
}

/// A study file, read and checked.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyFile {
    /// The results folder (relative to the study file).
    pub output: PathBuf,
    /// The inputs.
    #[serde(rename = "input")]
    pub inputs: Vec<InputSpec>,
    /// The grid of settings.
    #[serde(default)]
    pub settings: SettingsGrid,
    #[serde(default)]
    reference_setting: Option<Setting>,
    /// The study file's folder: relative paths start there.
    #[serde(skip)]
    pub dir: PathBuf,
    /// The study file.
    #[serde(skip)]
    pub path: PathBuf,
}

/// How many jobs one study may hold: a typo in a grid (a spacing list of thousands) is caught before
/// the machine is filled with volumes.
pub const MAX_JOBS: usize = 100_000;

impl StudyFile {
    /// Reads and checks `path`.
    pub fn read(path: &Path) -> Result<Self, StudyError> {
        let text = std::fs::read_to_string(path).map_err(|source| StudyError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and checks `text`, the study file at `path` (its folder starts the relative paths; no
    /// file is read).
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, StudyError> {
        let invalid = |problem: String| StudyError::Invalid {
            path: path.to_path_buf(),
            problem,
        };
        let mut study: StudyFile = toml::from_str(text).map_err(|e| invalid(e.to_string()))?;
        study.dir = path.parent().unwrap_or_else(|| Path::new(".")).to_path_buf();
        study.path = path.to_path_buf();
        if study.inputs.is_empty() {
            return Err(invalid("no [[input]] table: a study needs inputs".to_string()));
        }
        for (i, input) in study.inputs.iter().enumerate() {
            if input.paths.is_empty() {
                return Err(invalid(format!("input {}: `paths` is empty", i + 1)));
            }
        }
        for setting in study.settings().iter().chain(study.reference().iter()) {
            setting.validate().map_err(invalid)?;
        }
        Ok(study)
    }

    /// The output folder, resolved.
    pub fn output_dir(&self) -> PathBuf {
        self.dir.join(&self.output)
    }

    /// Every combination of the grid, in file order (the last key varying fastest).
    pub fn settings(&self) -> Vec<Setting> {
        // An absent key is one value: `None`, left to the config.
        fn values<T: Copy>(list: Option<&Vec<T>>) -> Vec<Option<T>> {
            list.map_or_else(|| vec![None], |v| v.iter().copied().map(Some).collect())
        }
        let g = &self.settings;
        let mut out = Vec::new();
        for method in values(g.method.as_ref()) {
            for compounding in values(g.compounding.as_ref()) {
                for accumulation in values(g.accumulation.as_ref()) {
                    for spacing_mm in values(g.spacing_mm.as_ref()) {
                        for fill_holes in g.fill_holes.clone().unwrap_or_else(|| vec![false]) {
                            for backend in g.backend.clone().unwrap_or_else(|| vec![BackendChoice::Auto]) {
                                out.push(Setting {
                                    method,
                                    compounding,
                                    accumulation,
                                    spacing_mm,
                                    fill_holes,
                                    backend,
                                });
                            }
                        }
                    }
                }
            }
        }
        out
    }

    /// The reference setting, when the study names one.
    pub fn reference(&self) -> Option<Setting> {
        self.reference_setting.clone()
    }

    /// The jobs: every input (globs expanded, sorted, duplicates once) times every setting, plus the
    /// reference setting of each input where it is not in the grid. Hashes every input file.
    pub fn jobs(&self) -> Result<Vec<Job>, StudyError> {
        let invalid = |problem: String| StudyError::Invalid {
            path: self.path.clone(),
            problem,
        };
        let reference_setting = self.reference();
        let mut settings = self.settings();
        if let Some(r) = &reference_setting
            && !settings.contains(r)
        {
            settings.push(r.clone());
        }
        let mut jobs = Vec::new();
        let mut names: BTreeMap<String, PathBuf> = BTreeMap::new();
        for (index, spec) in self.inputs.iter().enumerate() {
            let config = spec.config.as_ref().map(|c| self.dir.join(c));
            let config_hash = config.as_deref().map(hash_file).transpose()?;
            for input in self.expand(index, spec).map_err(invalid)? {
                let name = input_name(&input);
                if let Some(other) = names.get(&name)
                    && other != &input
                {
                    return Err(invalid(format!(
                        "two inputs are both named {name:?} ({} and {}): their volumes would share a folder",
                        other.display(),
                        input.display()
                    )));
                }
                names.insert(name.clone(), input.clone());
                let input_hash = hash_file(&input)?;
                let reference_volume = spec
                    .reference
                    .as_ref()
                    .map(|template| self.dir.join(template.replace("{name}", &name)));
                let reference_file_hash = match &reference_volume {
                    Some(path) if path.is_file() => Some(hash_file(path)?),
                    _ => None,
                };
                let image_to_reference = spec
                    .image_to_reference
                    .clone()
                    .unwrap_or_else(|| "ImageToReference".to_string());
                let mut input_jobs: Vec<Job> = settings
                    .iter()
                    .map(|setting| {
                        Job::new(
                            &input,
                            &name,
                            config.as_deref(),
                            &image_to_reference,
                            setting,
                            &[&input_hash, config_hash.as_deref().unwrap_or("")],
                        )
                    })
                    .collect();
                // A reference volume file wins over a reference setting.
                if let Some(path) = reference_volume {
                    let identity =
                        reference_file_hash.unwrap_or_else(|| format!("missing {}", path.display()));
                    for job in &mut input_jobs {
                        job.set_reference(Reference::Volume(path.clone()), &identity);
                    }
                } else if let Some(r) = &reference_setting {
                    let (key, volume) = input_jobs
                        .iter()
                        .find(|j| &j.setting == r)
                        .map(|j| (j.key.clone(), j.volume.clone()))
                        .ok_or_else(|| invalid("the reference setting has no job".to_string()))?;
                    for job in &mut input_jobs {
                        if job.key == key {
                            job.is_reference = true;
                        } else {
                            job.set_reference(
                                Reference::Setting {
                                    volume: volume.clone(),
                                },
                                &key,
                            );
                        }
                    }
                }
                jobs.extend(input_jobs);
                if jobs.len() > MAX_JOBS {
                    return Err(invalid(format!("more than {MAX_JOBS} jobs")));
                }
            }
        }
        Ok(jobs)
    }

    /// The input files of `spec`, sorted, each once: glob matches, a folder as its recording.
    fn expand(&self, index: usize, spec: &InputSpec) -> Result<Vec<PathBuf>, String> {
        let mut found = std::collections::BTreeSet::new();
        for pattern in &spec.paths {
            let full = self.dir.join(pattern);
            let full = full.to_string_lossy();
            let matches =
                glob::glob(&full).map_err(|e| format!("input {}: pattern {pattern:?}: {e}", index + 1))?;
            let mut any = false;
            for entry in matches {
                let path = entry.map_err(|e| format!("input {}: {e}", index + 1))?;
                any = true;
                found.insert(if path.is_dir() {
                    path.join("recording.igs.mha")
                } else {
                    path
                });
            }
            if !any {
                return Err(format!("input {}: {pattern:?} matches nothing", index + 1));
            }
        }
        Ok(found.into_iter().collect())
    }
}

/// The input's name: its file name without `.igs.mha`, `.mha` or `.mhd`; a sweep folder's
/// recording takes the folder's name.
pub(super) fn input_name(path: &Path) -> String {
    let file = path
        .file_name()
        .map_or_else(String::new, |f| f.to_string_lossy().into_owned());
    if file == "recording.igs.mha"
        && let Some(folder) = path.parent().and_then(Path::file_name)
    {
        return folder.to_string_lossy().into_owned();
    }
    for suffix in [".igs.mha", ".igs.mhd", ".mha", ".mhd"] {
        if let Some(stem) = file.strip_suffix(suffix) {
            return stem.to_string();
        }
    }
    file
}

/// SHA-256 of a file's bytes, hex.
pub(super) fn hash_file(path: &Path) -> Result<String, StudyError> {
    let mut file = std::fs::File::open(path).map_err(|source| StudyError::Input {
        path: path.to_path_buf(),
        source,
    })?;
    let mut hasher = Sha256::new();
    std::io::copy(&mut file, &mut hasher).map_err(|source| StudyError::Input {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(format!("{:x}", hasher.finalize()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The documented example is a valid study: 2 methods x 1 accumulation x 2 spacings x 2 hole
    /// fillings x 1 backend, and its reference setting.
    #[test]
    fn the_documented_example_reads_and_expands_its_grid() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/STUDY.example.toml");
        let study = StudyFile::read(&path).unwrap_or_else(|e| panic!("{e}"));
        let settings = study.settings();
        assert_eq!(settings.len(), 8);
        assert_eq!(settings[0].name(), "pnn-order-free-0.5mm-cpu");
        assert_eq!(settings[7].name(), "linear-order-free-1mm-holes-cpu");
        let reference = study.reference().unwrap_or_else(|| panic!("a reference setting"));
        assert!(settings.contains(&reference));
    }

    #[test]
    fn unknown_keys_and_bad_values_are_named() {
        let path = Path::new("STUDY.toml");
        for (text, expected) in [
            (
                "output = \"o\"\n[[input]]\npaths = [\"a\"]\n[settings]\nmethods = [\"pnn\"]\n",
                "methods",
            ),
            (
                "output = \"o\"\n[[input]]\npaths = [\"a\"]\n[settings]\nbackend = [\"tpu\"]\n",
                "line 5, column 11",
            ),
            (
                "output = \"o\"\n[[input]]\npaths = [\"a\"]\n[settings]\nbackend = [\"tpu\"]\n",
                "\"tpu\" is not auto, gpu or cpu",
            ),
            (
                "output = \"o\"\n[[input]]\npaths = [\"a\"]\n[reference_setting]\naccumulation = \"sum\"\n",
                "\"sum\" is not order-free or plus",
            ),
            (
                "output = \"o\"\n[[input]]\npaths = [\"a\"]\n[settings]\nspacing_mm = [0.0]\n",
                "spacing_mm",
            ),
            ("output = \"o\"\n[[input]]\npaths = []\n", "paths"),
        ] {
            let error = StudyFile::from_toml_str(text, path)
                .map(|_| ())
                .unwrap_err()
                .to_string();
            assert!(error.contains(expected), "{text:?}: {error}");
        }
    }
}
