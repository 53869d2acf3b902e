//! The experiment's summary: per set and magnitude, the three methods' errors, the Welch test of the two
//! sets, the Markdown tables beside the paper's figures, and the files written.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use marus_pipeline::registration::Decision;

use super::stats::{MeanSd, welch_t_test};
use super::{
    ExperimentError, GroupSummary, MethodSummary, MotionExperiment, MotionExperimentOptions, MotionKind,
    PaperReported, ScoredMethod, SetComparison, Summary, Trial, paper,
};

pub(super) fn group_summary(kind: MotionKind, magnitude: Option<f64>, trials: &[&Trial]) -> GroupSummary {
    let scored = |method: ScoredMethod| MethodSummary::of(trials.iter().filter_map(|t| t.method(method)));
    let latencies: Vec<f64> = trials.iter().filter_map(|t| t.detection_latency_ms).collect();
    GroupSummary {
        kind,
        magnitude,
        trials: trials.len(),
        detected: trials.iter().filter(|t| t.detected_s.is_some()).count(),
        resumed: trials
            .iter()
            .filter(|t| t.ours.is_some_and(|o| o.decision == Decision::Resume))
            .count(),
        detection_latency_ms: MeanSd::of(&latencies),
        paper_single_frame: scored(ScoredMethod::PaperSingleFrame),
        paper_averaged: scored(ScoredMethod::PaperAveraged),
        ours: scored(ScoredMethod::Ours),
    }
}

/// The summary of `trials` (per magnitude, per set, the set comparison).
#[allow(clippy::float_cmp)] // a trial's magnitude is copied from the options, never computed
pub fn summarise(trials: &[Trial], options: &MotionExperimentOptions) -> Summary {
    let mut groups = Vec::new();
    for (kind, magnitudes) in [
        (MotionKind::Translation, &options.translations_mm),
        (MotionKind::Rotation, &options.rotations_deg),
    ] {
        if magnitudes.is_empty() {
            continue;
        }
        let set: Vec<&Trial> = trials.iter().filter(|t| t.kind == kind).collect();
        for &magnitude in magnitudes {
            let level: Vec<&Trial> = set.iter().copied().filter(|t| t.magnitude == magnitude).collect();
            groups.push(group_summary(kind, Some(magnitude), &level));
        }
        groups.push(group_summary(kind, None, &set));
    }
    let e_mc_of = |kind: MotionKind, method: ScoredMethod| -> Vec<f64> {
        trials
            .iter()
            .filter(|t| t.kind == kind)
            .filter_map(|t| t.method(method).map(|m| m.e_mc_mm))
            .collect()
    };
    let set_comparison = ScoredMethod::ALL
        .iter()
        .map(|&method| SetComparison {
            method,
            welch: welch_t_test(
                &e_mc_of(MotionKind::Translation, method),
                &e_mc_of(MotionKind::Rotation, method),
            ),
        })
        .collect();
    let ours_true_path_max_mm = trials
        .iter()
        .filter_map(|t| t.ours.map(|o| o.true_path_max_mm))
        .reduce(f64::max);
    Summary {
        groups,
        set_comparison,
        paper: PaperReported {
            translation_e_mc_mm: [paper::TRANSLATION_E_MC_MM.0, paper::TRANSLATION_E_MC_MM.1],
            rotation_e_mc_mm: [paper::ROTATION_E_MC_MM.0, paper::ROTATION_E_MC_MM.1],
            fraction_below_4mm: paper::FRACTION_BELOW_4_MM,
            t_test_p: paper::T_TEST_P,
        },
        ours_true_path_max_mm,
    }
}

pub(super) fn mean_sd_cell(value: Option<MeanSd>) -> String {
    value.map_or_else(|| "–".to_owned(), |v| format!("{:.2} ± {:.2}", v.mean, v.sd))
}

pub(super) fn group_label(group: &GroupSummary) -> String {
    match group.magnitude {
        Some(m) => format!("{} {m} {}", group.kind.name(), group.kind.unit()),
        None => format!("**{} set**", group.kind.name()),
    }
}

/// The tables of `experiment.md` (Markdown; also what the CLI prints).
#[allow(clippy::float_cmp)] // a trial's magnitude is copied from the options, never computed
pub fn markdown_tables(experiment: &MotionExperiment) -> String {
    let summary = &experiment.summary;
    let mut out = String::new();
    let p = &experiment.protocol;
    let _ = writeln!(
        out,
        "Motion-compensation experiment (paper Sec. III-B) on the digital twin: {} trials per magnitude, seed {}, \
         marker noise {:?} mm (across / along the optical axis) per {} Hz frame.\n",
        p.trials_per_magnitude, p.seed, p.marker_sd_mm, p.marker_rate_hz
    );
    let _ = writeln!(
        out,
        "### e_mc (the paper's measure, Eq. 6), mm: mean ± sd and the fraction below 4 mm\n"
    );
    let _ = write!(out, "| set | paper (reported) | trials | detected | resumed |");
    for method in ScoredMethod::ALL {
        let _ = write!(out, " {} | < 4 mm |", method.label());
    }
    let _ = writeln!(out);
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|---|---|");
    for group in &summary.groups {
        let reported = match (group.kind, group.magnitude) {
            (MotionKind::Translation, None) => format!(
                "{:.1} ± {:.1} (> 75 % < 4 mm)",
                summary.paper.translation_e_mc_mm[0], summary.paper.translation_e_mc_mm[1]
            ),
            (MotionKind::Rotation, None) => format!(
                "{:.1} ± {:.1} (> 75 % < 4 mm)",
                summary.paper.rotation_e_mc_mm[0], summary.paper.rotation_e_mc_mm[1]
            ),
            _ => String::new(),
        };
        let _ = write!(
            out,
            "| {} | {reported} | {} | {} | {} |",
            group_label(group),
            group.trials,
            group.detected,
            group.resumed
        );
        for method in ScoredMethod::ALL {
            match group.method(method) {
                Some(m) => {
                    let _ = write!(
                        out,
                        " {} | {:.0} % |",
                        mean_sd_cell(Some(m.e_mc_mm)),
                        100.0 * m.e_mc_below_4mm
                    );
                }
                None => {
                    let _ = write!(out, " – | – |");
                }
            }
        }
        let _ = writeln!(out);
    }
    let _ = writeln!(
        out,
        "\nTranslation set vs rotation set (Welch's t-test on e_mc; the paper: p = {}):\n",
        summary.paper.t_test_p
    );
    for comparison in &summary.set_comparison {
        match &comparison.welch {
            Some(w) => {
                let _ = writeln!(
                    out,
                    "- {}: t = {:.2}, df = {:.1}, p = {:.2}",
                    comparison.method.label(),
                    w.t,
                    w.df,
                    w.p_two_sided
                );
            }
            None => {
                let _ = writeln!(out, "- {}: not enough trials", comparison.method.label());
            }
        }
    }
    let _ = writeln!(
        out,
        "\n### True errors (the twin's ground truth): on the drawn sweep path (RMS per trial: mean ± sd; \
         largest point error of any trial), at the paper's check marker, and of the estimated motion\n"
    );
    let _ = write!(out, "| set |");
    for method in ScoredMethod::ALL {
        let _ = write!(out, " {}: path RMS | path max |", method.label());
    }
    let _ = writeln!(
        out,
        " ours: check marker | ours: rotation, deg | ours: translation | ours: predicted path error |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|---|---|");
    for group in &summary.groups {
        let _ = write!(out, "| {} |", group_label(group));
        for method in ScoredMethod::ALL {
            match group.method(method) {
                Some(m) => {
                    let _ = write!(
                        out,
                        " {} | {:.2} |",
                        mean_sd_cell(Some(m.true_path_rms_mm)),
                        m.true_path_max_mm
                    );
                }
                None => {
                    let _ = write!(out, " – | – |");
                }
            }
        }
        let expected: Vec<f64> = experiment
            .trials
            .iter()
            .filter(|t| t.kind == group.kind && group.magnitude.is_none_or(|m| t.magnitude == m))
            .filter_map(|t| t.expected_path_error_mm)
            .collect();
        match group.ours {
            Some(m) => {
                let _ = writeln!(
                    out,
                    " {} | {} | {} | {} |",
                    mean_sd_cell(Some(m.true_check_marker_mm)),
                    mean_sd_cell(Some(m.rotation_error_deg)),
                    mean_sd_cell(Some(m.translation_error_mm)),
                    mean_sd_cell(MeanSd::of(&expected))
                );
            }
            None => {
                let _ = writeln!(out, " – | – | – | – |");
            }
        }
    }
    if let Some(max) = summary.ours_true_path_max_mm {
        let _ = writeln!(
            out,
            "\nOurs: largest true error anywhere on the sweep path over all trials: {max:.2} mm (target: < 1.5 mm)."
        );
    }
    out
}

/// The files written by [`write_outputs`].
#[derive(Debug, Clone)]
pub struct ExperimentFiles {
    /// `experiment.json`.
    pub json: PathBuf,
    /// `experiment.md`.
    pub markdown: PathBuf,
}

/// Writes `experiment.json` and `experiment.md` into `dir` (created if missing).
pub fn write_outputs(experiment: &MotionExperiment, dir: &Path) -> Result<ExperimentFiles, ExperimentError> {
    let output = |path: &Path| {
        let path = path.to_path_buf();
        move |source| ExperimentError::Output { path, source }
    };
    std::fs::create_dir_all(dir).map_err(output(dir))?;
    let json = dir.join("experiment.json");
    let text = serde_json::to_string_pretty(experiment).map_err(|e| ExperimentError::Output {
        path: json.clone(),
        source: std::io::Error::other(e),
    })?;
    std::fs::write(&json, text).map_err(output(&json))?;
    let markdown = dir.join("experiment.md");
    let text = format!(
        "# Motion-compensation experiment on the digital twin\n\n{}\n## Protocol\n\n{}\n",
        markdown_tables(experiment),
        experiment.protocol.description
    );
    std::fs::write(&markdown, text).map_err(output(&markdown))?;
    Ok(ExperimentFiles { json, markdown })
}
