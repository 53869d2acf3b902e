//! One job of a study: an input compounded with one setting, its volume written and its figures
//! measured (time, peak memory, coverage, agreement with its reference) into a [`Row`].

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context as _;
use marus_engine::compare::{CompareGrid, CompareOptions, compare};
use marus_engine::compound::{
    Accumulation, BackendChoice, CompoundJob, CompounderOptions, Compounding, Method, PlusFileReconstruction,
    ReconstructionOverrides, compound_job, reconstruction_from_file,
};
use marus_engine::io::{
    ReadLimits, VolumeWriteOptions, frames_from_sequence, read_sequence, read_volume, write_volume,
};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// One combination of the settings grid. `None`: the input's PLUS config says (or, without one,
/// `marus compound`'s default), exactly as the flag left out of `marus compound`. Each choice reads
/// and writes by its `marus compound` name (`pnn`, `order-free`, ...), in the study file as in a
/// job's JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Setting {
    /// `pnn`, `linear`, `vnn`.
    pub method: Option<Method>,
    /// `mean`, `max`, `latest`.
    pub compounding: Option<Compounding>,
    /// `plus`, `order-free`.
    pub accumulation: Option<Accumulation>,
    /// Isotropic voxel spacing, mm.
    pub spacing_mm: Option<f64>,
    /// Hole filling on, or as the config says.
    #[serde(default)]
    pub fill_holes: bool,
    /// `auto` (the default), `gpu`, `cpu`.
    #[serde(default)]
    pub backend: BackendChoice,
}

impl Setting {
    /// Checks the values their types do not: the spacing.
    pub fn validate(&self) -> Result<(), String> {
        if let Some(s) = self.spacing_mm
            && !(s.is_finite() && s >= 0.05)
        {
            return Err(format!("settings.spacing_mm {s}: must be at least 0.05 mm"));
        }
        Ok(())
    }

    /// Whether the job may run on the GPU (`gpu`, or `auto` where there is one): such jobs share the
    /// one device, one at a time.
    pub fn may_use_gpu(&self) -> bool {
        self.backend != BackendChoice::Cpu
    }

    /// A file-name-safe name of the values the setting gives, e.g. `linear-order-free-0.5mm-holes-cpu`
    /// (what it leaves to the config is not named: `pnn-cpu`).
    pub fn name(&self) -> String {
        let mut parts: Vec<String> = [
            self.method.map(Method::name),
            self.compounding.map(Compounding::name),
            self.accumulation.map(Accumulation::name),
        ]
        .into_iter()
        .flatten()
        .map(str::to_string)
        .collect();
        if let Some(s) = self.spacing_mm {
            parts.push(format!("{s}mm"));
        }
        if self.fill_holes {
            parts.push("holes".to_string());
        }
        parts.push(self.backend.name().to_string());
        parts.join("-")
    }
}

/// What a job's volume is compared with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Reference {
    /// A volume file given for the input.
    Volume(PathBuf),
    /// The volume of the input's reference-setting job (relative to the output folder).
    Setting {
        /// Its volume, relative to the output folder.
        volume: PathBuf,
    },
}

/// One (input, setting) pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Job {
    /// The sequence file.
    pub input: PathBuf,
    /// The input's name (its folder under `volumes/`).
    pub input_name: String,
    /// Its PLUS configuration.
    pub config: Option<PathBuf>,
    /// The image-to-reference transform's name.
    pub image_to_reference: String,
    /// The setting.
    pub setting: Setting,
    /// What the volume is compared with.
    pub reference: Option<Reference>,
    /// Whether this is the input's reference-setting job (run before the others).
    pub is_reference: bool,
    /// Hash of the input's and config's bytes, the setting and the reference: the job's identity.
    pub key: String,
    /// The volume, relative to the output folder.
    pub volume: PathBuf,
}

/// Whether a job finished.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JobStatus {
    /// Its volume and figures are there.
    Done,
    /// It failed; `error` says why.
    Error,
}

/// A job's figures (one row of `results.csv`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// The input's name.
    pub input: String,
    /// The input file.
    pub input_path: String,
    /// The setting's name.
    pub setting: String,
    /// The job's key.
    pub key: String,
    /// Done or error.
    pub status: JobStatus,
    /// Why it failed.
    pub error: Option<String>,
    /// The method used (the config's where the setting left it).
    pub method: Option<String>,
    /// The compounding mode used.
    pub compounding: Option<String>,
    /// The accumulation used.
    pub accumulation: Option<String>,
    /// Voxel spacing used, mm (x).
    pub spacing_mm: Option<f64>,
    /// Whether holes were filled.
    pub fill_holes: Option<bool>,
    /// The backend that ran it, with its adapter.
    pub backend: Option<String>,
    /// Frames in the input.
    pub frames: Option<usize>,
    /// Frames compounded.
    pub frames_compounded: Option<usize>,
    /// Volume size, voxels (`XxYxZ`).
    pub dims: Option<String>,
    /// Compounding time (insertion and hole filling), s.
    pub compound_s: Option<f64>,
    /// The whole job (reading, compounding, writing, comparing), s.
    pub total_s: Option<f64>,
    /// Peak resident memory of the process that ran the job, MiB (the job's own when it ran alone in
    /// its process, as the local runner and a one-thread Dask worker run it).
    pub peak_memory_mib: Option<f64>,
    /// Fraction of the volume's voxels with data.
    pub coverage: Option<f64>,
    /// What it was compared with.
    pub reference: Option<String>,
    /// Mean absolute difference from the reference where both have data, grey levels.
    pub mae: Option<f64>,
    /// Root mean square difference from the reference where both have data, grey levels.
    pub rmse: Option<f64>,
    /// Fraction of the overlap within +-2 grey levels of the reference.
    pub within_2: Option<f64>,
    /// Fraction of all voxels inside both boxes within +-2 (PLUS's regression check).
    pub within_2_all: Option<f64>,
    /// The volume, relative to the output folder.
    pub volume: Option<String>,
}

impl Job {
    /// A job without a reference; `hashes` are the input's and config's content hashes.
    pub(super) fn new(
        input: &Path,
        input_name: &str,
        config: Option<&Path>,
        image_to_reference: &str,
        setting: &Setting,
        hashes: &[&str],
    ) -> Self {
        let mut job = Self {
            input: input.to_path_buf(),
            input_name: input_name.to_string(),
            config: config.map(Path::to_path_buf),
            image_to_reference: image_to_reference.to_string(),
            setting: setting.clone(),
            reference: None,
            is_reference: false,
            key: String::new(),
            volume: Path::new("volumes")
                .join(input_name)
                .join(format!("{}.mha", setting.name())),
        };
        let setting_json = serde_json::to_string(setting).unwrap_or_default();
        // The name too: two inputs with the same bytes (a copy) are two jobs with two volumes.
        job.key = hash_parts(&[
            "marus-study-job-1",
            input_name,
            &hashes.join("/"),
            image_to_reference,
            &setting_json,
        ]);
        job
    }

    /// Sets the reference; `identity` (its file's hash, or its job's key) enters the key.
    pub(super) fn set_reference(&mut self, reference: Reference, identity: &str) {
        self.reference = Some(reference);
        self.key = hash_parts(&[&self.key, "reference", identity]);
    }

    /// The row file, relative to the output folder.
    pub fn row_path(&self) -> PathBuf {
        Path::new("rows").join(format!("{}.json", self.key))
    }

    /// The job's row when it is done in `output` (its row says done and its volume is there).
    pub fn done_row(&self, output: &Path) -> Option<Row> {
        let text = std::fs::read_to_string(output.join(self.row_path())).ok()?;
        let row: Row = serde_json::from_str(&text).ok()?;
        (row.status == JobStatus::Done && row.key == self.key && output.join(&self.volume).is_file())
            .then_some(row)
    }

    /// A row saying the job failed with `error`.
    pub fn error_row(&self, error: &str) -> Row {
        self.row(JobStatus::Error, Some(error.to_string()))
    }

    /// The job's row with `status`, its figures still empty.
    fn row(&self, status: JobStatus, error: Option<String>) -> Row {
        Row {
            input: self.input_name.clone(),
            input_path: self.input.display().to_string(),
            setting: self.setting.name(),
            key: self.key.clone(),
            status,
            error,
            method: None,
            compounding: None,
            accumulation: None,
            spacing_mm: None,
            fill_holes: None,
            backend: None,
            frames: None,
            frames_compounded: None,
            dims: None,
            compound_s: None,
            total_s: None,
            peak_memory_mib: None,
            coverage: None,
            reference: None,
            mae: None,
            rmse: None,
            within_2: None,
            within_2_all: None,
            volume: None,
        }
    }
}

fn hash_parts(parts: &[&str]) -> String {
    let mut hasher = Sha256::new();
    for part in parts {
        hasher.update(part.as_bytes());
        hasher.update([0u8]);
    }
    // 128 bits: collision-free for any study, and a short file name.
    format!("{:x}", hasher.finalize())[..32].to_string()
}

/// Runs `job` into `output` and returns its row, which is also written to `output/rows/` (done or
/// error). Never panics on a bad input: its error is the row's. The volume is written under a
/// temporary name and renamed, then the row: a job killed midway leaves nothing that counts as done.
pub fn run_job(job: &Job, output: &Path) -> Row {
    let started = Instant::now();
    reset_peak_memory();
    let row = match compound_into(job, output, started) {
        Ok(row) => row,
        Err(e) => job.error_row(&format!("{e:#}")),
    };
    let row_path = output.join(job.row_path());
    let json = serde_json::to_string_pretty(&row).unwrap_or_default();
    if let Err(e) = write_atomically(&row_path, json.as_bytes()) {
        return job.error_row(&format!("writing {}: {e}", row_path.display()));
    }
    row
}

fn compound_into(job: &Job, output: &Path, started: Instant) -> anyhow::Result<Row> {
    let s = &job.setting;
    let overrides = ReconstructionOverrides {
        method: s.method,
        compounding: s.compounding,
        accumulation: s.accumulation,
        fill_holes: s.fill_holes,
        spacing_mm: s.spacing_mm,
    };
    let PlusFileReconstruction { plus, config, spec } =
        reconstruction_from_file(job.config.as_deref(), &overrides)?;
    let sequence = read_sequence(&job.input, &ReadLimits::default())
        .with_context(|| format!("reading sequence {}", job.input.display()))?;
    let frames = frames_from_sequence(&sequence, plus.as_ref(), &job.image_to_reference)
        .with_context(|| format!("placing the frames of {}", job.input.display()))?;
    drop(sequence);
    let options = CompounderOptions {
        backend: s.backend,
        ..CompounderOptions::default()
    };
    let result = compound_job(
        &frames[..],
        &CompoundJob::new(&config, &spec, &options),
        |_, _| {},
    )?;
    let volume = &result.volume;
    let volume_path = output.join(&job.volume);
    // Written whole to a temporary file beside it, then renamed.
    let temporary = temporary_path(&volume_path);
    if let Some(parent) = volume_path.parent() {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    write_volume(&temporary, volume, VolumeWriteOptions::default())
        .with_context(|| format!("writing {}", temporary.display()))?;
    sync_and_rename(&temporary, &volume_path)?;
    let covered = volume.voxels.iter().filter(|&&v| v > 0).count();
    let mut row = job.row(JobStatus::Done, None);
    row.method = Some(config.method.name().to_string());
    row.compounding = Some(config.compounding.name().to_string());
    row.accumulation = Some(config.accumulation.name().to_string());
    row.spacing_mm = Some(volume.geometry.spacing_mm.x);
    row.fill_holes = Some(!config.hole_filling.is_empty());
    row.backend = Some(result.backend.to_string());
    row.frames = Some(frames.len());
    row.frames_compounded = Some((result.stats.frames_accepted - result.stats.frames_outside) as usize);
    let [nx, ny, nz] = volume.geometry.dims;
    row.dims = Some(format!("{nx}x{ny}x{nz}"));
    row.compound_s = Some(result.timings.insert_s + result.timings.fill_s);
    row.coverage = Some(covered as f64 / volume.voxels.len().max(1) as f64);
    row.volume = Some(job.volume.display().to_string());
    if let Some(reference) = &job.reference {
        let (name, path) = match reference {
            Reference::Volume(path) => (path.display().to_string(), path.clone()),
            Reference::Setting { volume } => (volume.display().to_string(), output.join(volume)),
        };
        let reference_volume = read_volume(&path, &ReadLimits::default())
            .with_context(|| format!("reading the reference {}", path.display()))?;
        let options = CompareOptions {
            grid: CompareGrid::Second,
            ..CompareOptions::default()
        };
        let comparison = compare(volume.into(), (&reference_volume).into(), &options)?;
        row.reference = Some(name);
        row.within_2_all = Some(comparison.within_tolerance_all);
        if let Some(m) = comparison.metrics {
            row.mae = Some(m.mae);
            row.rmse = Some(m.rmse);
            row.within_2 = Some(m.within_tolerance);
        }
    }
    row.total_s = Some(started.elapsed().as_secs_f64());
    row.peak_memory_mib = peak_memory_mib();
    Ok(row)
}

/// A temporary name beside `path`, unique to this process.
fn temporary_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    // The extension stays last: the volume writer chooses the format by it.
    path.with_file_name(format!(".partial-{}-{name}", std::process::id()))
}

fn sync_and_rename(temporary: &Path, path: &Path) -> anyhow::Result<()> {
    std::fs::File::open(temporary)
        .and_then(|f| f.sync_all())
        .with_context(|| format!("syncing {}", temporary.display()))?;
    std::fs::rename(temporary, path).with_context(|| format!("renaming to {}", path.display()))
}

/// Writes `bytes` to `path` through a temporary file and a rename.
fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)?;
    }
    let temporary = temporary_path(path);
    std::fs::write(&temporary, bytes)?;
    std::fs::File::open(&temporary)?.sync_all()?;
    std::fs::rename(&temporary, path)
}

/// Resets the process's peak resident memory (Linux: `clear_refs` 5), so that the peak read after a
/// job is the job's when the process runs one job at a time. Elsewhere nothing happens, and the peak is
/// the process's since it started.
pub fn reset_peak_memory() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// The process's peak resident memory since it started or since [`reset_peak_memory`] (Linux
/// `VmHWM`), MiB; `None` where the system does not say.
pub fn peak_memory_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}
