//! marus-study: compounding studies: many recordings times many settings, each (input, setting) pair a job whose
//! volume and figures land in one output folder, restartable and idempotent.
//!
//! ```text
//!   STUDY.toml --StudyFile::read--> inputs (globs: PLUS sequences, marus sweep folders) x settings grid
//!              --StudyFile::jobs--> Job { input, config, setting, reference, key }
//!   Job --run_job--> OUT/volumes/<input>/<setting>.mha   (written under a temporary name, then renamed)
//!                    OUT/rows/<key>.json                 (the job's Row; its presence means done)
//!   rows --write_results--> OUT/results.csv (one row per job), OUT/summary.html
//! ```
//!
//! A job's key is a hash of its input file's bytes, its PLUS config's bytes, its reference's identity
//! and its setting: a rerun of the study skips every job whose row says done and whose volume is
//! there, and redoes the rest (a changed input or setting gets a new key, so its old row no longer
//! counts). A job that fails (a corrupt input) records its error in its row, the others go on, and a
//! rerun tries it again. A job killed midway leaves at most a temporary file, which never counts as
//! done.
//!
//! The local runner ([`run_local`]) runs jobs on a pool of worker processes sized to the cores, the
//! jobs that may use the GPU one at a time; Python's `marus.study` runs the same jobs as Dask tasks.

mod file;
mod job;
mod results;

pub use file::{InputSpec, SettingsGrid, StudyError, StudyFile};
pub use job::{Job, JobStatus, Row, Setting, peak_memory_mib, reset_peak_memory, run_job};
pub use results::{RESULTS_COLUMNS, read_rows, write_results};

use std::path::Path;
use std::sync::{Mutex, PoisonError};

/// Runs every job of `jobs` not already done in `output`, with at most `workers` CPU jobs at a time
/// and one job at a time that may use the GPU (backend `gpu` or `auto`), each through `run` (the CLI
/// runs each in its own process, so that its peak memory is its own). Returns every job's row, in the
/// order of `jobs`; `progress` sees each row as it is finished or found done.
pub fn run_local(
    jobs: &[Job],
    output: &Path,
    workers: usize,
    run: &(dyn Fn(&Job) -> Row + Sync),
    progress: &(dyn Fn(&Row, bool) + Sync),
) -> Vec<Row> {
    let mut rows: Vec<Option<Row>> = jobs.iter().map(|job| job.done_row(output)).collect();
    for row in rows.iter().flatten() {
        progress(row, true);
    }
    // References first: a job compares its volume with its reference setting's, which must exist.
    let pending: Vec<usize> = (0..jobs.len()).filter(|&i| rows[i].is_none()).collect();
    let (first, rest): (Vec<usize>, Vec<usize>) = pending.iter().partition(|&&i| jobs[i].is_reference);
    for wave in [first, rest] {
        let (gpu, cpu): (Vec<usize>, Vec<usize>) = wave.iter().partition(|&&i| jobs[i].setting.may_use_gpu());
        let (gpu, cpu) = (Mutex::new(gpu.into_iter()), Mutex::new(cpu.into_iter()));
        let finished = Mutex::new(Vec::new());
        // A lane takes the next job of its queue until it is empty: one lane for the GPU queue, as
        // many as the workers for the CPU queue.
        let lane = |queue: &Mutex<std::vec::IntoIter<usize>>| {
            loop {
                let next = queue.lock().unwrap_or_else(PoisonError::into_inner).next();
                let Some(i) = next else { break };
                let row = run(&jobs[i]);
                progress(&row, false);
                finished
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .push((i, row));
            }
        };
        std::thread::scope(|scope| {
            scope.spawn(|| lane(&gpu));
            for _ in 0..workers.max(1) {
                scope.spawn(|| lane(&cpu));
            }
        });
        for (i, row) in finished.into_inner().unwrap_or_else(PoisonError::into_inner) {
            rows[i] = Some(row);
        }
    }
    rows.into_iter()
        .zip(jobs)
        .map(|(row, job)| row.unwrap_or_else(|| job.error_row("the job was not run")))
        .collect()
}
