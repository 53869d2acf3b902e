//! End-to-end tests of `marus study`: a study of three inputs (PLUS's spine recording, a sequence made
//! from it, and a corrupt file) times four settings gives the volumes `marus compound` gives for each
//! job, byte for byte, one row per job in `results.csv` (the corrupt input's rows carrying its error),
//! the reference comparison, and a rerun that redoes only what is not done.

#![allow(clippy::unwrap_used)]

mod support;

use std::path::{Path, PathBuf};

use marus_engine::io::{ReadLimits, read_sequence, write_sequence};
use support::{marus, marus_command, printed, temp_dir, volume, voxel_difference};

const NN_MEAN: &str = "config/PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml";

/// The study folder: `spine.igs.mha` (PLUS's), `spine_odd.igs.mha` (its odd frames), `broken.igs.mha`
/// (not a sequence), the config, and `study.toml`.
fn study_folder() -> tempfile::TempDir {
    let dir = temp_dir("marus-study-");
    let spine = marus_testdata::plus_file("SpinePhantomFreehand.igs.mha");
    std::fs::copy(&spine, dir.path().join("spine.igs.mha")).unwrap();
    let mut odd = read_sequence(&spine, &ReadLimits::default()).unwrap();
    odd.frames = odd.frames.into_iter().skip(1).step_by(2).collect();
    write_sequence(&dir.path().join("spine_odd.igs.mha"), &odd, false).unwrap();
    std::fs::write(
        dir.path().join("broken.igs.mha"),
        "ObjectType = Image\nNDims = 3\nDimSize = 9999999 9999999 9999999\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n",
    )
    .unwrap();
    std::fs::copy(marus_testdata::plus_file(NN_MEAN), dir.path().join("config.xml")).unwrap();
    std::fs::write(
        dir.path().join("study.toml"),
        r#"output = "out"

[[input]]
paths = ["*.igs.mha"]
config = "config.xml"

[settings]
method = ["pnn", "linear"]
spacing_mm = [1.0, 2.0]
backend = ["cpu"]

[reference_setting]
method = "pnn"
spacing_mm = 1.0
backend = "cpu"
"#,
    )
    .unwrap();
    dir
}

fn rows(csv: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header, marus_study::RESULTS_COLUMNS);
    lines.map(split_csv).collect()
}

/// Splits one CSV line, honouring quotes.
fn split_csv(line: &str) -> Vec<String> {
    let (mut fields, mut field, mut quoted, mut chars) =
        (Vec::new(), String::new(), false, line.chars().peekable());
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                field.push('"');
                chars.next();
            }
            ('"', _) => quoted = !quoted,
            (',', false) => fields.push(std::mem::take(&mut field)),
            _ => field.push(c),
        }
    }
    fields.push(field);
    fields
}

fn column(name: &str) -> usize {
    marus_study::RESULTS_COLUMNS
        .iter()
        .position(|c| *c == name)
        .unwrap()
}

fn run_study(study: &Path, workers: &str) -> String {
    let out = marus(&["study", study.to_str().unwrap(), "--workers", workers]);
    let text = printed(&out);
    assert!(out.status.success(), "marus study failed: {text}");
    text
}

#[test]
fn a_study_gives_marus_compound_volumes_one_row_per_job_and_reruns_only_what_is_not_done() {
    let dir = study_folder();
    let study = dir.path().join("study.toml");
    let printed_first = run_study(&study, "2");
    eprintln!("{printed_first}");
    let output = dir.path().join("out");
    let table = rows(&output.join("results.csv"));
    assert_eq!(table.len(), 12, "3 inputs x 4 settings");
    let (status, error, volume_col) = (column("status"), column("error"), column("volume"));
    let done: Vec<&Vec<String>> = table.iter().filter(|r| r[status] == "done").collect();
    let failed: Vec<&Vec<String>> = table.iter().filter(|r| r[status] == "error").collect();
    assert_eq!((done.len(), failed.len()), (8, 4));
    for row in &failed {
        assert_eq!(row[column("input")], "broken");
        assert!(
            row[error].contains("broken.igs.mha"),
            "the error names the input: {}",
            row[error]
        );
    }

    // Each done job's volume is `marus compound`'s with the same flags, byte for byte.
    for row in &done {
        let method = &row[column("method")];
        let spacing = &row[column("spacing_mm")];
        let compound_out = dir.path().join(format!(
            "compound-{}-{method}-{spacing}.mha",
            row[column("input")]
        ));
        let out = marus_command()
            .args([
                "compound",
                "--backend",
                "cpu",
                "--method",
                method,
                "--spacing",
                spacing,
            ])
            .arg("--input")
            .arg(&row[column("input_path")])
            .arg("--config")
            .arg(dir.path().join("config.xml"))
            .arg("--output")
            .arg(&compound_out)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", printed(&out));
        let (a, b) = (volume(&output.join(&row[volume_col])), volume(&compound_out));
        assert_eq!(a.geometry, b.geometry);
        assert_eq!(
            voxel_difference(&a, &b),
            (0, 0),
            "{} {}",
            row[column("input")],
            row[column("setting")]
        );
        let peak: f64 = row[column("peak_memory_mib")].parse().unwrap();
        assert!(peak > 1.0, "peak memory {peak} MiB");
        let coverage: f64 = row[column("coverage")].parse().unwrap();
        assert!(coverage > 0.01 && coverage <= 1.0, "coverage {coverage}");
    }

    // Against the reference setting (pnn at 1 mm): the reference has no figures, the linear splat at
    // 1 mm differs by a few grey levels where both have data, and the 2 mm volumes are resampled onto
    // the reference's lattice.
    let mae = column("mae");
    for row in &done {
        let setting = &row[column("setting")];
        if setting.starts_with("pnn") && row[column("spacing_mm")] == "1.0" {
            assert!(row[mae].is_empty(), "the reference job compares with nothing");
        } else {
            let value: f64 = row[mae].parse().unwrap();
            assert!(value > 0.0 && value < 40.0, "{setting}: MAE {value}");
            let within: f64 = row[column("within_2")].parse().unwrap();
            assert!((0.0..=1.0).contains(&within));
        }
    }
    assert!(
        std::fs::read_to_string(output.join("summary.html"))
            .unwrap()
            .contains("<img src=\"data:image/png;base64,")
    );

    // A rerun redoes nothing that is done (the volumes stay the same files), and retries the failures.
    let modified = |p: &Path| std::fs::metadata(p).unwrap().modified().unwrap();
    let volumes: Vec<(PathBuf, std::time::SystemTime)> = done
        .iter()
        .map(|r| {
            let p = output.join(&r[volume_col]);
            let t = modified(&p);
            (p, t)
        })
        .collect();
    let printed_again = run_study(&study, "1");
    assert_eq!(printed_again.matches("done before").count(), 8, "{printed_again}");
    assert_eq!(printed_again.matches("error:").count(), 4, "{printed_again}");
    for (path, time) in &volumes {
        assert_eq!(modified(path), *time, "{} was rewritten", path.display());
    }

    // A job killed midway leaves a partial volume and no row: the rerun does that job again, only it.
    let victim = &done[3];
    let key = &victim[column("key")];
    std::fs::remove_file(output.join("rows").join(format!("{key}.json"))).unwrap();
    let victim_volume = output.join(&victim[volume_col]);
    let partial = victim_volume.with_file_name(".partial-99999-killed.mha");
    std::fs::write(&partial, "half a volume").unwrap();
    let printed_third = run_study(&study, "2");
    assert_eq!(printed_third.matches("done before").count(), 7, "{printed_third}");
    assert_eq!(printed_third.matches("done in").count(), 1, "{printed_third}");
    let table_after = rows(&output.join("results.csv"));
    assert_eq!(table_after.len(), 12);
    assert_eq!(table_after.iter().filter(|r| r[status] == "done").count(), 8);
}

#[test]
fn a_bad_study_file_names_its_problem() {
    let dir = study_folder();
    let study = dir.path().join("study.toml");
    for (text, expected) in [
        ("output = \"out\"\n", "input"),
        (
            "output = \"out\"\n[[input]]\npaths = [\"none-*.mha\"]\n",
            "matches nothing",
        ),
        (
            "output = \"out\"\n[[input]]\npaths = [\"*.igs.mha\"]\n[settings]\nmethod = [\"cubic\"]\n",
            "\"cubic\" is not pnn, linear or vnn",
        ),
        (
            "output = \"out\"\n[[input]]\npaths = [\"*.igs.mha\"]\n[settings]\nspacing = [1.0]\n",
            "spacing",
        ),
    ] {
        std::fs::write(&study, text).unwrap();
        let out = marus(&["study", study.to_str().unwrap()]);
        let said = printed(&out);
        assert!(!out.status.success(), "{text}");
        assert!(said.contains(expected), "{text:?}: {said}");
        assert!(!said.contains("panicked"), "{said}");
    }
}

/// A reference volume per input: PLUS's own output for its spine recording and config. The study's
/// job with the config's settings meets PLUS's regression bound against it: at least 99 % of the voxels
/// within +-2 grey levels.
#[test]
fn a_reference_volume_per_input_is_compared_with_plus_regression_tolerance() {
    let dir = temp_dir("marus-study-reference-");
    std::fs::copy(
        marus_testdata::plus_file("SpinePhantomFreehand.igs.mha"),
        dir.path().join("spine.igs.mha"),
    )
    .unwrap();
    std::fs::copy(marus_testdata::plus_file(NN_MEAN), dir.path().join("config.xml")).unwrap();
    std::fs::create_dir(dir.path().join("references")).unwrap();
    std::fs::copy(
        marus_testdata::plus_file(marus_testdata::NN_MEAN_REFERENCE),
        dir.path().join("references/spine.mha"),
    )
    .unwrap();
    let study = dir.path().join("study.toml");
    std::fs::write(
        &study,
        "output = \"out\"\n[[input]]\npaths = [\"spine.igs.mha\"]\nconfig = \"config.xml\"\n\
         reference = \"references/{name}.mha\"\n[settings]\nbackend = [\"cpu\"]\n",
    )
    .unwrap();
    run_study(&study, "1");
    let table = rows(&dir.path().join("out/results.csv"));
    assert_eq!(table.len(), 1);
    let row = &table[0];
    assert_eq!(row[column("status")], "done", "{row:?}");
    assert!(row[column("reference")].ends_with("references/spine.mha"));
    let within: f64 = row[column("within_2_all")].parse().unwrap();
    assert!(within >= 0.99, "{within:.4} of the voxels within +-2 of PLUS's");
    let mae: f64 = row[column("mae")].parse().unwrap();
    assert!(mae < 1.0, "MAE {mae} grey levels against PLUS's volume");
}
