//! Compounding studies from Python: the study file's jobs, one job run (the GIL released), and the
//! results table, for `marus.study` (`python/marus/study.py`), which runs the jobs on a local pool or
//! as Dask tasks. Jobs and rows cross the boundary as JSON text: a Dask task then carries a plain
//! string to whichever worker runs it.
//!
//! ```text
//!  study_jobs(path)            -> (output folder, [job JSON], [done row JSON or None], [may use the GPU])   (marus_study::StudyFile)
//!  run_study_job(job, output)  -> row JSON      (marus_study::run_job: volume + rows/<key>.json)
//!  write_study_results(output, [row JSON]) -> (results.csv, summary.html)
//! ```

use std::path::PathBuf;

use marus_study::{Job, Row, StudyFile, run_job, write_results};
use pyo3::prelude::*;

use crate::errors::config_err;

/// `study_jobs`'s answer: the output folder, and per job its JSON, its done row's JSON, whether it may
/// use the GPU.
type StudyJobs = (String, Vec<String>, Vec<Option<String>>, Vec<bool>);

/// The jobs of the study file at `path`: `(output, jobs, done, gpu)`, the job JSONs in order and, for
/// each, its row JSON when it is already done in `output` and whether it may use the GPU (such jobs run
/// one at a time; `Setting::may_use_gpu`, the rule the CLI's pool follows).
#[pyfunction]
pub fn study_jobs(py: Python<'_>, path: PathBuf) -> PyResult<StudyJobs> {
    py.detach(move || {
        let study = StudyFile::read(&path).map_err(|e| e.to_string())?;
        let output = study.output_dir();
        let jobs = study.jobs().map_err(|e| e.to_string())?;
        let mut texts = Vec::with_capacity(jobs.len());
        let mut done = Vec::with_capacity(jobs.len());
        let gpu = jobs.iter().map(|job| job.setting.may_use_gpu()).collect();
        for job in &jobs {
            texts.push(serde_json::to_string(job).map_err(|e| e.to_string())?);
            done.push(
                job.done_row(&output)
                    .map(|row| serde_json::to_string(&row))
                    .transpose()
                    .map_err(|e| e.to_string())?,
            );
        }
        Ok((output.display().to_string(), texts, done, gpu))
    })
    .map_err(|e: String| config_err(e))
}

/// Runs one job (its JSON from `study_jobs`) into `output` and returns its row JSON; a failing input
/// gives a row with `status` `"error"`, never an exception.
#[pyfunction]
pub fn run_study_job(py: Python<'_>, job: &str, output: PathBuf) -> PyResult<String> {
    let job: Job = serde_json::from_str(job).map_err(|e| config_err(format!("not a study job: {e}")))?;
    let row = py.detach(move || run_job(&job, &output));
    serde_json::to_string(&row).map_err(|e| config_err(e.to_string()))
}

/// Writes `output/results.csv` and `output/summary.html` from the row JSONs; returns their paths.
#[pyfunction]
pub fn write_study_results(py: Python<'_>, output: PathBuf, rows: Vec<String>) -> PyResult<(String, String)> {
    let rows = rows
        .into_iter()
        .map(|r| serde_json::from_str::<Row>(&r))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| config_err(format!("not a study row: {e}")))?;
    let [csv, html] = py
        .detach(move || write_results(&output, &rows))
        .map_err(|e| config_err(e.to_string()))?;
    Ok((csv.display().to_string(), html.display().to_string()))
}
