//! `marus study STUDY.toml`: many recordings times many settings (see the `marus-study` crate), on a pool of
//! worker processes sized to the cores, each job in a process of its own so that its peak memory is its
//! own and a crash takes only that job down.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Context as _;
use marus_study::{Job, JobStatus, Row, StudyFile, run_job, run_local, write_results};

/// `marus study STUDY.toml [--workers N] [--list]`
#[derive(clap::Args, Debug)]
pub struct StudyArgs {
    /// The study file (TOML: `output`, `[[input]]` globs with their PLUS config and reference,
    /// `[settings]` lists, `[reference_setting]`).
    #[arg(required_unless_present = "job")]
    pub study: Option<PathBuf>,
    /// CPU jobs at a time [default: the cores]; jobs that may use the GPU run one at a time.
    #[arg(long)]
    pub workers: Option<usize>,
    /// List the jobs and whether each is done, and run none.
    #[arg(long)]
    pub list: bool,
    /// Run the one job in this file into `--output` (what the study's worker processes run).
    #[arg(long, hide = true, requires = "output")]
    pub job: Option<PathBuf>,
    /// The study's output folder (with `--job`).
    #[arg(long, hide = true)]
    pub output: Option<PathBuf>,
}

pub fn run(args: &StudyArgs) -> anyhow::Result<()> {
    if let (Some(job_path), Some(output)) = (&args.job, &args.output) {
        let text =
            std::fs::read_to_string(job_path).with_context(|| format!("reading {}", job_path.display()))?;
        let job: Job = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a study job", job_path.display()))?;
        let row = run_job(&job, output);
        println!("{}", serde_json::to_string(&row)?);
        return Ok(());
    }
    let study_path = args.study.as_deref().context("give the study file")?;
    let study = StudyFile::read(study_path)?;
    let output = study.output_dir();
    let jobs = study.jobs()?;
    if args.list {
        for job in &jobs {
            let state = if job.done_row(&output).is_some() {
                "done"
            } else {
                "to do"
            };
            println!(
                "{state:6} {} {} ({})",
                job.input_name,
                job.setting.name(),
                job.key
            );
        }
        return Ok(());
    }
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    let workers = args.workers.unwrap_or(cores).max(1);
    // Each worker process compounds on its share of the cores.
    let threads = (cores / workers).max(1);
    let exe = std::env::current_exe().context("finding the marus executable for the worker processes")?;
    println!(
        "study {}: {} jobs ({} inputs x {} settings), {workers} workers -> {}",
        study_path.display(),
        jobs.len(),
        jobs.iter()
            .map(|j| &j.input)
            .collect::<std::collections::BTreeSet<_>>()
            .len(),
        jobs.len()
            / jobs
                .iter()
                .map(|j| &j.input)
                .collect::<std::collections::BTreeSet<_>>()
                .len()
                .max(1),
        output.display()
    );
    let run = |job: &Job| run_in_process(&exe, job, &output, threads);
    let progress = |row: &Row, already: bool| {
        let what = match (row.status, already) {
            (JobStatus::Done, true) => "done before".to_string(),
            (JobStatus::Done, false) => format!("done in {:.2} s", row.total_s.unwrap_or(0.0)),
            (JobStatus::Error, _) => format!("error: {}", row.error.as_deref().unwrap_or("")),
        };
        println!("  {} {}: {what}", row.input, row.setting);
    };
    let rows = run_local(&jobs, &output, workers, &run, &progress);
    let [csv, html] = write_results(&output, &rows)
        .with_context(|| format!("writing the results into {}", output.display()))?;
    let failed = rows.iter().filter(|r| r.status == JobStatus::Error).count();
    println!(
        "{} jobs: {} done, {failed} failed -> {} and {}",
        rows.len(),
        rows.len() - failed,
        csv.display(),
        html.display()
    );
    Ok(())
}

/// Runs `job` in a `marus study --job` process with `threads` compounding threads and returns its row
/// (an error row when the process died without one).
fn run_in_process(exe: &Path, job: &Job, output: &Path, threads: usize) -> Row {
    let job_path = output.join("jobs").join(format!("{}.json", job.key));
    let written = std::fs::create_dir_all(output.join("jobs"))
        .and_then(|()| std::fs::write(&job_path, serde_json::to_string_pretty(job).unwrap_or_default()));
    if let Err(e) = written {
        return job.error_row(&format!("writing {}: {e}", job_path.display()));
    }
    let finished = Command::new(exe)
        .args(["study", "--job"])
        .arg(&job_path)
        .arg("--output")
        .arg(output)
        .env("RAYON_NUM_THREADS", threads.to_string())
        .output();
    match finished {
        Ok(out) if out.status.success() => String::from_utf8_lossy(&out.stdout)
            .lines()
            .last()
            .and_then(|line| serde_json::from_str(line).ok())
            .unwrap_or_else(|| job.error_row("the worker process gave no row")),
        Ok(out) => job.error_row(&format!(
            "the worker process failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        )),
        Err(e) => job.error_row(&format!("starting the worker process: {e}")),
    }
}
