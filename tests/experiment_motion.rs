//! `marus experiment motion`: the paper's movement-compensation protocol (Sec. III-B) on the digital twin.
//! The library run (4 trials per magnitude, 64 trials, a few seconds in the dev profile) checks what the
//! experiment measures; one small run of the binary checks the CLI contract (the files exist and parse,
//! the table stands beside the paper's numbers, bad input is refused).

#![allow(clippy::unwrap_used)]
#![allow(clippy::float_cmp)] // trial magnitudes are copied from the options, never computed

mod support;

use marus::experiment::{
    MeanSd, MotionExperiment, MotionExperimentOptions, MotionKind, ScoredMethod, TrialOutcome,
    run_motion_experiment,
};
use marus_pipeline::registration::Decision;
use support::marus_command;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * (1.0 + a.abs().max(b.abs()))
}

#[test]
fn every_motion_is_compensated_within_the_target_and_beats_the_paper_method() {
    const TRIALS: usize = 4;
    const SET_SIZE: usize = 4 * TRIALS;
    let options = MotionExperimentOptions {
        trials: TRIALS,
        seed: 11,
        ..MotionExperimentOptions::default()
    };
    let experiment = run_motion_experiment(&options, &mut |_, _, _| {}).unwrap();
    eprintln!("{}", marus::experiment::markdown_tables(&experiment));
    assert_eq!(experiment.trials.len(), 2 * SET_SIZE);

    for trial in &experiment.trials {
        let name = format!("{} {} #{}", trial.kind.name(), trial.magnitude, trial.trial);
        assert_eq!(trial.outcome, TrialOutcome::Reregistered, "{name}");
        assert_eq!(trial.false_detections, 0, "{name}: a stop before the motion");
        assert_eq!(trial.markers_used, 5, "{name}");
        // Detected while moving: the 5 mm threshold is crossed well within the motion.
        let latency_ms = trial.detection_latency_ms.unwrap();
        assert!(
            latency_ms > 0.0 && latency_ms < 1000.0 * trial.motion.duration_s,
            "{name}: {latency_ms} ms"
        );
        let ours = trial.ours.unwrap();
        assert_eq!(ours.decision, Decision::Resume, "{name}");
        // The target: under 1.5 mm everywhere on the sweep path, in every trial.
        assert!(
            ours.true_path_max_mm < 1.5,
            "{name}: {} mm",
            ours.true_path_max_mm
        );
        // The rotation is least determined about the block's long axis: the markers spread ±40 mm across
        // it, the still-window means (30 frames before, 30 after) differ by 1.5 mm * sqrt(2/30) = 0.39 mm
        // along the optical axis, so that tilt has an sd of about 0.39 / (33 mm * sqrt(5)) = 0.3 degrees.
        // 1.5 degrees is 5 sd (the 80-trial protocol run's largest: 1.03 degrees).
        assert!(
            ours.rotation_error_deg < 1.5,
            "{name}: {} deg",
            ours.rotation_error_deg
        );
        for method in ScoredMethod::ALL {
            let m = trial.method(method).unwrap();
            assert!(
                m.e_mc_mm.is_finite() && m.e_mc_mm > 0.0 && m.e_mc_mm < 10.0,
                "{name} {method:?}: e_mc {}",
                m.e_mc_mm
            );
            assert!(m.true_path_rms_mm.is_finite() && m.true_path_rms_mm <= m.true_path_max_mm);
        }
    }

    let summary = &experiment.summary;
    for kind in [MotionKind::Translation, MotionKind::Rotation] {
        let set = summary
            .groups
            .iter()
            .find(|g| g.kind == kind && g.magnitude.is_none())
            .unwrap();
        assert_eq!(
            (set.trials, set.detected, set.resumed),
            (SET_SIZE, SET_SIZE, SET_SIZE),
            "{kind:?}"
        );
        let ours = set.ours.unwrap();
        let paper = set.paper_single_frame.unwrap();
        // Ours beats the paper's method, on the same trials, where it matters: on the sweep path.
        assert!(
            ours.true_path_rms_mm.mean < 0.5 * paper.true_path_rms_mm.mean,
            "{kind:?}: ours {} mm vs paper {} mm",
            ours.true_path_rms_mm.mean,
            paper.true_path_rms_mm.mean
        );
        assert!(ours.true_path_rms_mm.mean < 1.0, "{kind:?}");
        // On 1 s still-window means (30 frames) the noise is sqrt(30) times smaller than on single frames,
        // so e_mc on them (the paper's Eq. 6, and ours, the leave-one-out RMS) stays under the 1.5 mm target.
        let averaged = set.paper_averaged.unwrap();
        for (method, e_mc) in [("averaged", averaged.e_mc_mm), ("ours", ours.e_mc_mm)] {
            assert!(e_mc.mean < 1.5, "{kind:?} {method}: e_mc {} mm", e_mc.mean);
        }
        // The single-frame Eq. 6 on the twin's Kinect-like noise lands on the paper's scale (3.1 / 2.9 mm):
        // a trial's value has an sd of about 1.5 mm, so the mean of 16 has about 0.4 mm; 1.5 to 4.5 mm is
        // the paper's values ± about 1.5 mm, more than 3 sd of that mean.
        assert!(
            (1.5..4.5).contains(&paper.e_mc_mm.mean),
            "{kind:?}: paper-method e_mc {} mm",
            paper.e_mc_mm.mean
        );
    }

    // The summary matches the per-trial numbers.
    for group in &summary.groups {
        let members: Vec<_> = experiment
            .trials
            .iter()
            .filter(|t| t.kind == group.kind && group.magnitude.is_none_or(|m| t.magnitude == m))
            .collect();
        assert_eq!(group.trials, members.len());
        for method in ScoredMethod::ALL {
            let e_mc: Vec<f64> = members
                .iter()
                .filter_map(|t| t.method(method).map(|m| m.e_mc_mm))
                .collect();
            let path: Vec<f64> = members
                .iter()
                .filter_map(|t| t.method(method).map(|m| m.true_path_rms_mm))
                .collect();
            let s = group.method(method).unwrap();
            let (e, p) = (MeanSd::of(&e_mc).unwrap(), MeanSd::of(&path).unwrap());
            assert_eq!(s.n, e_mc.len());
            assert!(
                close(s.e_mc_mm.mean, e.mean) && close(s.e_mc_mm.sd, e.sd),
                "{method:?}"
            );
            assert!(close(s.true_path_rms_mm.mean, p.mean) && close(s.true_path_rms_mm.sd, p.sd));
            let below = e_mc.iter().filter(|&&v| v < 4.0).count() as f64 / e_mc.len() as f64;
            assert!(close(s.e_mc_below_4mm, below));
        }
    }
    for comparison in &summary.set_comparison {
        let w = comparison.welch.unwrap();
        assert_eq!((w.n_a, w.n_b), (SET_SIZE, SET_SIZE));
        assert!(w.t.is_finite() && (0.0..=1.0).contains(&w.p_two_sided), "{w:?}");
    }
    let largest = experiment
        .trials
        .iter()
        .map(|t| t.ours.unwrap().true_path_max_mm)
        .fold(0.0, f64::max);
    assert!(close(summary.ours_true_path_max_mm.unwrap(), largest));
}

#[test]
fn cli_writes_the_experiment_files() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("experiment");
    let status = marus_command()
        .args([
            "experiment",
            "motion",
            "--trials",
            "1",
            "--seed",
            "5",
            "--quiet",
            "--output",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let json = std::fs::read_to_string(out.join("experiment.json")).unwrap();
    let experiment: MotionExperiment = serde_json::from_str(&json).unwrap();
    assert_eq!(experiment.protocol.trials_per_magnitude, 1);
    assert_eq!(experiment.trials.len(), 8);
    assert!(
        experiment
            .trials
            .iter()
            .all(|t| t.ours.is_some_and(|o| o.true_path_max_mm < 1.5))
    );
    let markdown = std::fs::read_to_string(out.join("experiment.md")).unwrap();
    assert!(
        markdown.contains("| **translation set** | 3.1 ± 1.0 (> 75 % < 4 mm) | 4 | 4 | 4 |"),
        "{markdown}"
    );
    assert!(
        markdown.contains("| **rotation set** | 2.9 ± 0.7 (> 75 % < 4 mm) | 4 | 4 | 4 |"),
        "{markdown}"
    );
    assert!(markdown.contains("| rotation 40 deg |"), "{markdown}");

    let refused = marus_command()
        .args(["experiment", "motion", "--trials", "0", "--output"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--trials must be in 1..=10000, got 0"));
}
