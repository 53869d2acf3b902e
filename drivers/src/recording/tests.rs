//! The format's tests: the file as PLUS reads it, writer -> reader round trips, the journal's recovery
//! after a crash, and the reader's and recovery's errors on bad input.

use std::path::{Path, PathBuf};

use marus_engine::GrayImage;
use marus_engine::io::{NamedTransform, ReadLimits, Sequence, SequenceFrame, ToolStatus, read_sequence};
use nalgebra::{Isometry3, Matrix4, Vector3};

use super::names::{COMPOUNDED, CONTACT_FORCE_N, IMAGE_TO_PROBE, PROBE_TO_BASE, SEGMENT_ID, SKIP_REASON};
use super::{
    RecordedFrame, Recording, RecordingError, RecordingWriter, SkipReason, partial_dir_for, recover,
};

/// Five 4x3 frames, one per kind of frame the controller records: not sweeping (no pose, no force),
/// compounded, withheld while the object moved (a reference pose that is not OK), no pose, no contact.
fn frames() -> Vec<RecordedFrame> {
    let probe_from_image = Matrix4::new(
        0.0, 0.0, 0.0, 0.0, 0.25, 0.0, 0.0, -0.375, 0.0, 0.25, 0.0, 0.125, 0.0, 0.0, 0.0, 1.0,
    );
    let pose = |x: f64| {
        Isometry3::new(
            Vector3::new(600.0 + x, -12.345_678_9, 150.1),
            Vector3::new(0.3, -0.1, 2.9),
        )
    };
    let frame =
        |i: u8, time_s: f64, placed_at: Option<f64>, segment: u32, skip_reason: Option<SkipReason>| {
            RecordedFrame {
                time_s,
                image: GrayImage::new(4, 3, (0..12).map(|k| k * 7 + i).collect::<Vec<u8>>()).expect("4x3"),
                probe_from_image,
                base_from_probe: placed_at.map(pose),
                reference_from_image: placed_at.map(|x| pose(x * 0.5).to_homogeneous() * probe_from_image),
                segment,
                compounded: skip_reason.is_none(),
                skip_reason,
                contact_force_n: None,
            }
        };
    let mut frames = vec![
        frame(0, 0.1 + 0.2, None, 0, Some(SkipReason::NotSweeping)),
        frame(1, 0.32, Some(1.0), 0, None),
        frame(2, 1.0 / 3.0, Some(2.0), 1, Some(SkipReason::ObjectMoving)),
        frame(3, 0.5, None, 1, Some(SkipReason::NoPose)),
        frame(4, 0.52, Some(3.0), 1, Some(SkipReason::NoContact)),
    ];
    for (frame, force) in frames
        .iter_mut()
        .zip([None, Some(4.500_49), Some(-0.0004), Some(3.0), Some(12.0)])
    {
        frame.contact_force_n = force;
    }
    frames
}

fn write(output: &Path, frames: &[RecordedFrame]) -> usize {
    let mut writer = RecordingWriter::create(output).expect("create");
    for frame in frames {
        writer.record(frame).expect("record");
    }
    writer.finish().expect("finish")
}

/// A copy of the journal of `frames` as a run killed after recording them leaves it.
fn journal_of(dir: &Path, frames: &[RecordedFrame]) -> PathBuf {
    let output = dir.join("killed").join("recording.igs.mha");
    std::fs::create_dir_all(output.parent().expect("parent")).expect("dir");
    let mut writer = RecordingWriter::create(&output).expect("create");
    for frame in frames {
        writer.record(frame).expect("record");
    }
    let journal = dir.join("journal");
    std::fs::create_dir_all(&journal).expect("dir");
    for name in ["frames.jsonl", "pixels.u8"] {
        std::fs::copy(partial_dir_for(&output).join(name), journal.join(name)).expect("copy");
    }
    journal
}

fn header(path: &Path) -> String {
    let bytes = std::fs::read(path).expect("read");
    let end = bytes
        .windows(24)
        .position(|w| w == b"ElementDataFile = LOCAL\n")
        .expect("a local data element");
    String::from_utf8(bytes[..end].to_vec()).expect("a text header")
}

#[test]
fn the_sequence_is_written_field_for_field_as_before() {
    let dir = tempfile::tempdir().expect("tempdir");
    let output = dir.path().join("recording.igs.mha");
    assert_eq!(write(&output, &frames()[..3]), 3);
    // The per-frame lines are the recording's; the lines above them are the engine's sequence writer's.
    let text = header(&output);
    let header: Vec<&str> = text.lines().filter(|l| l.starts_with("Seq_")).collect();
    // Written by the recorder before the format had its own module: the format has not changed since.
    let expected = include_str!("written_frames.txt");
    assert_eq!(header, expected.lines().collect::<Vec<_>>());
    let sequence = read_sequence(&output, &ReadLimits::default()).expect("read");
    assert_eq!(sequence.frames.len(), 3);
    for (read, written) in sequence.frames.iter().zip(&frames()) {
        assert_eq!(read.image.as_ref(), Some(&written.image));
    }
}

#[test]
fn a_recording_reads_back_as_it_was_recorded() {
    let dir = tempfile::tempdir().expect("tempdir");
    let output = dir.path().join("recording.igs.mha");
    let written = frames();
    assert_eq!(write(&output, &written), written.len());
    let recording = Recording::read(&output).expect("read");
    assert_eq!(recording.frames.len(), written.len());
    assert_eq!(recording.first_time_s().to_bits(), (0.1_f64 + 0.2).to_bits());
    for (read, written) in recording.frames.iter().zip(&written) {
        // Times and matrices come back bit for bit.
        assert_eq!(read.time_s.to_bits(), written.time_s.to_bits());
        assert_eq!(read.image, written.image);
        assert_eq!(read.probe_from_image, written.probe_from_image);
        assert_eq!(read.segment, written.segment);
        assert_eq!(read.compounded, written.compounded);
        assert_eq!(read.skip_reason, written.skip_reason);
        // Forces are written with three decimals (N).
        assert_eq!(
            read.contact_force_n.map(|f| (f * 1000.0).round()),
            written.contact_force_n.map(|f| (f * 1000.0).round())
        );
        // The pose goes through its matrix: within 1e-9 mm and 1e-12 rad.
        match (read.base_from_probe, written.base_from_probe) {
            (Some(a), Some(b)) => {
                assert!((a.translation.vector - b.translation.vector).amax() < 1e-9);
                assert!(a.rotation.angle_to(&b.rotation) < 1e-12);
            }
            (a, b) => assert_eq!(a.is_some(), b.is_some()),
        }
        // Only a compounded frame's corrected pose is OK in the file.
        let expected = written.reference_from_image.filter(|_| written.compounded);
        assert_eq!(read.reference_from_image, expected);
    }
}

#[test]
fn a_writer_dropped_midway_leaves_the_recording_it_would_have_finished() {
    let dir = tempfile::tempdir().expect("tempdir");
    let finished = dir.path().join("finished.igs.mha");
    write(&finished, &frames());
    let dropped = dir.path().join("dropped.igs.mha");
    {
        let mut writer = RecordingWriter::create(&dropped).expect("create");
        for frame in &frames() {
            writer.record(frame).expect("record");
        }
        assert_eq!(writer.frames(), frames().len());
    }
    assert_eq!(
        std::fs::read(&dropped).expect("dropped"),
        std::fs::read(&finished).expect("finished")
    );
    assert!(
        !partial_dir_for(&dropped).exists(),
        "the journal was turned into the recording"
    );
}

#[test]
fn recovery_rebuilds_the_file_the_writer_would_have_finished() {
    let dir = tempfile::tempdir().expect("tempdir");
    let finished = dir.path().join("finished.igs.mha");
    write(&finished, &frames());
    let journal = journal_of(dir.path(), &frames());
    let recovered = dir.path().join("recovered.igs.mha");
    assert_eq!(recover(&journal, &recovered).expect("recover"), frames().len());
    assert_eq!(
        std::fs::read(&recovered).expect("recovered"),
        std::fs::read(&finished).expect("finished")
    );
}

#[test]
fn recovery_keeps_every_frame_before_a_cut_short_end() {
    let dir = tempfile::tempdir().expect("tempdir");
    let journal = journal_of(dir.path(), &frames());
    let entries = std::fs::read_to_string(journal.join("frames.jsonl")).expect("journal");
    let pixels = std::fs::read(journal.join("pixels.u8")).expect("pixels");
    let kept = frames().len() - 1;
    let read_recovered = |name: &str| {
        let output = dir.path().join(name);
        assert_eq!(recover(&journal, &output).expect("recover"), kept, "{name}");
        Recording::read(&output).expect("read").frames
    };
    // Killed while writing the last journal line: its pixels are there, its entry is cut short.
    std::fs::write(journal.join("frames.jsonl"), &entries[..entries.len() - 40]).expect("write");
    let recovered = read_recovered("line.igs.mha");
    assert_eq!(
        recovered.last().map(|f| f.time_s),
        Some(frames()[kept - 1].time_s)
    );
    // Killed while writing the last frame's pixels: its entry is not written yet.
    let complete_lines: String = entries.lines().take(kept).flat_map(|l| [l, "\n"]).collect();
    std::fs::write(journal.join("frames.jsonl"), complete_lines).expect("write");
    std::fs::write(journal.join("pixels.u8"), &pixels[..pixels.len() - 5]).expect("write");
    assert_eq!(read_recovered("pixels.igs.mha").len(), kept);
    // Killed between the last frame's pixels and its entry.
    std::fs::write(journal.join("pixels.u8"), &pixels).expect("write");
    assert_eq!(read_recovered("entry.igs.mha").len(), kept);
}

#[test]
fn a_damaged_journal_is_an_error_naming_its_line() {
    let dir = tempfile::tempdir().expect("tempdir");
    let journal = journal_of(dir.path(), &frames()[..3]);
    let entries = std::fs::read_to_string(journal.join("frames.jsonl")).expect("journal");
    let output = dir.path().join("recovered.igs.mha");
    let recover_with = |second_line: &str| {
        let lines: Vec<&str> = entries.lines().collect();
        let text = format!("{}\n{second_line}\n{}\n", lines[0], lines[2]);
        std::fs::write(journal.join("frames.jsonl"), text).expect("write");
        recover(&journal, &output).map_err(|e| e.to_string())
    };
    let second = entries.lines().nth(1).expect("a second line");
    for (damaged, problem) in [
        (second[..second.len() - 1].to_string(), "EOF"),
        (
            second.replace("\"width\":4,\"height\":3", "\"width\":10000,\"height\":10000"),
            "implausible frame size 10000x10000",
        ),
        (
            second.replace("\"width\":4", "\"width\":0"),
            "implausible frame size 0x3",
        ),
        (second.replace("\"width\":4", "\"width\":2"), "frame size changed"),
        (
            second.replace("\"skip_reason\":null", "\"skip_reason\":\"Bored\""),
            "unknown skip reason \"Bored\"",
        ),
    ] {
        let message = recover_with(&damaged).expect_err(problem);
        assert!(
            message.contains("frames.jsonl, line 2") && message.contains(problem),
            "{problem}: {message}"
        );
    }
    assert!(!output.exists(), "nothing is written from a damaged journal");
    std::fs::write(journal.join("frames.jsonl"), "").expect("write");
    assert!(matches!(
        recover(&journal, &output),
        Err(RecordingError::Empty { .. })
    ));
    let message = recover(&dir.path().join("nowhere"), &output)
        .expect_err("no journal")
        .to_string();
    assert!(message.contains("nowhere/frames.jsonl"), "{message}");
}

#[test]
fn a_frame_of_another_size_and_an_empty_recording_are_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let output = dir.path().join("recording.igs.mha");
    let mut writer = RecordingWriter::create(&output).expect("create");
    let mut frame = frames().remove(0);
    writer.record(&frame).expect("record");
    frame.image = GrayImage::filled(3, 4, 0).expect("3x4");
    let message = writer.record(&frame).expect_err("another size").to_string();
    assert_eq!(message, "frame 1 is 3x4 but the recording is 4x3");
    assert_eq!(writer.frames(), 1);
    let empty = RecordingWriter::create(&dir.path().join("empty.igs.mha")).expect("create");
    assert!(matches!(empty.finish(), Err(RecordingError::Empty { .. })));
}

#[test]
fn a_bad_frame_is_an_error_naming_frame_and_field() {
    let image = GrayImage::filled(4, 3, 7).expect("image");
    let read = |frame: SequenceFrame| {
        let mut sequence = Sequence::new([4, 3]);
        sequence.frames.push(frame);
        Recording::from_sequence(&sequence, Path::new("recording.igs.mha"))
    };
    let message = read(SequenceFrame::new(Some(image.clone()), Some(0.0)))
        .expect_err("no ImageToProbe")
        .to_string();
    assert!(
        message.contains("recording.igs.mha, frame 0") && message.contains("ImageToProbeTransform"),
        "{message}"
    );
    let transform = |name: &str, m: Matrix4<f64>| NamedTransform::new(name, m, ToolStatus::Ok).expect("name");
    let placed = SequenceFrame::new(Some(image), Some(0.0))
        .with_transform(transform(IMAGE_TO_PROBE, Matrix4::identity()));
    assert!(read(placed.clone()).is_ok());
    for (field, value, problem) in [
        (
            SKIP_REASON,
            "Bored",
            "is not one of NotSweeping, ObjectMoving, NoPose, NoContact",
        ),
        (COMPOUNDED, "yes", "is not 0 or 1"),
        (SEGMENT_ID, "-1", "is not a segment number"),
        (CONTACT_FORCE_N, "NaN", "is not a force"),
    ] {
        let message = read(placed.clone().with_field(field, value))
            .expect_err(field)
            .to_string();
        assert_eq!(
            message,
            format!("recording.igs.mha, frame 0: `{field}` {value:?} {problem}")
        );
    }
    let not_rigid = placed.with_transform(transform(PROBE_TO_BASE, Matrix4::identity() * 2.0));
    assert_eq!(
        read(not_rigid).expect_err("a scaled pose").to_string(),
        "recording.igs.mha, frame 0: `ProbeToBaseTransform` is not a rigid transform"
    );
    let message = Recording::from_sequence(&Sequence::new([4, 3]), Path::new("recording.igs.mha"))
        .expect_err("no frames")
        .to_string();
    assert_eq!(message, "recording.igs.mha: the recording has no frames");
}
