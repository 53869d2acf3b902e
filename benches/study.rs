//! `marus study` against `marus compound` run job by job (criterion; figures in BENCHMARKS.md):
//!
//! - `study/spine_x8/workers_{1,2}`: a study of PLUS's `SpinePhantom` recording (21 frames, its NN MEAN
//!   config) times 8 settings (pnn and linear at 0.5, 0.75, 1 and 2 mm, CPU), from an empty output
//!   folder: expansion, input hashing, 8 worker processes, the volumes, rows, `results.csv` and
//!   `summary.html`;
//! - `study/spine_x8/compound_each`: the same 8 volumes by 8 `marus compound` runs one after the other.
//!
//! The study's overhead per job is `(workers_1 - compound_each) / 8`. Run with
//! `cargo bench --bench study`.

#![allow(missing_docs, clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};

const NN_MEAN: &str = "config/PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml";
const SPACINGS: [f64; 4] = [0.5, 0.75, 1.0, 2.0];

fn study_folder() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        marus_testdata::plus_file("SpinePhantomFreehand.igs.mha"),
        dir.path().join("spine.igs.mha"),
    )
    .unwrap();
    std::fs::copy(marus_testdata::plus_file(NN_MEAN), dir.path().join("config.xml")).unwrap();
    std::fs::write(
        dir.path().join("study.toml"),
        format!(
            "output = \"out\"\n[[input]]\npaths = [\"spine.igs.mha\"]\nconfig = \"config.xml\"\n\
             [settings]\nmethod = [\"pnn\", \"linear\"]\nspacing_mm = {SPACINGS:?}\nbackend = [\"cpu\"]\n"
        ),
    )
    .unwrap();
    dir
}

fn run(command: &mut Command) {
    let out = command.output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

fn study(dir: &Path, workers: usize) {
    let _ = std::fs::remove_dir_all(dir.join("out"));
    run(Command::new(env!("CARGO_BIN_EXE_marus"))
        .arg("study")
        .arg(dir.join("study.toml"))
        .args(["--workers", &workers.to_string()]));
}

fn compound_each(dir: &Path) {
    for method in ["pnn", "linear"] {
        for spacing in SPACINGS {
            run(Command::new(env!("CARGO_BIN_EXE_marus"))
                .args(["compound", "--backend", "cpu", "--method", method])
                .args(["--spacing", &spacing.to_string()])
                .arg("--input")
                .arg(dir.join("spine.igs.mha"))
                .arg("--config")
                .arg(dir.join("config.xml"))
                .arg("--output")
                .arg(dir.join(format!("each-{method}-{spacing}.mha"))));
        }
    }
}

fn bench(c: &mut Criterion) {
    let dir = study_folder();
    let mut group = c.benchmark_group("study/spine_x8");
    group.sample_size(10).measurement_time(Duration::from_secs(30));
    group.bench_function("workers_1", |b| b.iter(|| study(dir.path(), 1)));
    group.bench_function("workers_2", |b| b.iter(|| study(dir.path(), 2)));
    group.bench_function("compound_each", |b| b.iter(|| compound_each(dir.path())));
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
