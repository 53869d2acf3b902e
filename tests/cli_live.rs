//! `marus live` against a pyigtl server playing `data/plus/SpinePhantomFreehand.igs.mha` as PLUS Server
//! would (`drivers/tests/peers/plus_server_playback.py`): `Image_Reference` with the `ImageToReference`
//! composed from the `NN_MEAN` config, or the image plus ProbeToTracker/ReferenceToTracker TRANSFORMs.
//! The live volume is compared with `marus compound` on the same file and config: same geometry (to
//! 1e-3 mm) and all but < 0.1 % of the voxels equal (measured: 155 of 1 636 110, up to 15 grey levels:
//! the wire carries f32 matrices, which moves a few nearest-neighbour assignments); and, compounded
//! offline from the frames exactly as they were received (f32-rounded poses), byte for byte identical.
//! A served volume reaches a 3D Slicer-like client (pyigtl).
#![allow(clippy::unwrap_used)]

#[path = "../drivers/tests/peers/support.rs"]
mod peers;
mod support;

use std::path::{Path, PathBuf};

use marus_drivers::igtl::ImageMatrix;
use marus_engine::Volume;
use marus_engine::compound::{
    BackendChoice, CompoundConfig, Compounder, CompounderOptions, GeometrySpec, plus_auto_geometry,
    plus_geometry,
};
use marus_engine::io::{ReadLimits, frames_from_sequence, read_plus_config, read_sequence};
use nalgebra::Vector4;
use peers::{Peer, free_port};
use support::{marus, printed, volume, voxel_difference};

fn shared_plus() -> PathBuf {
    marus_testdata::plus_dir()
}

/// Runs `marus ARGS`, which must succeed; returns what it printed.
fn marus_succeeds(args: &[&str]) -> String {
    let out = marus(args);
    let text = printed(&out);
    assert!(out.status.success(), "marus {args:?} failed:\n{text}");
    text
}

fn compound_reference(dir: &Path) -> Volume {
    let plus = shared_plus();
    let out = dir.join("compound.mha");
    marus_succeeds(&[
        "compound",
        "--input",
        plus.join("SpinePhantomFreehand.igs.mha").to_str().unwrap(),
        "--config",
        plus.join("config/PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml")
            .to_str()
            .unwrap(),
        "--backend",
        "cpu",
        "--output",
        out.to_str().unwrap(),
    ]);
    volume(&out)
}

/// A PLUS Server playback of the sequence with the `NN_MEAN` config in `mode` at 40 frames/s, listening.
fn play(mode: &str) -> (Peer, u16) {
    let plus = shared_plus();
    let config = plus.join("config/PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml");
    let port = free_port();
    let peer = Peer::python_script(
        "plus_server_playback.py",
        &[
            port.to_string(),
            plus.join("SpinePhantomFreehand.igs.mha").display().to_string(),
            config.display().to_string(),
            mode.to_owned(),
            "--rate".into(),
            "40".into(),
        ],
    );
    peer.wait_for("listening");
    (peer, port)
}

fn live(dir: &Path, mode: &str, extra: &[&str]) -> (Volume, String) {
    let config = shared_plus().join("config/PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml");
    let (_peer, port) = play(mode); // kept alive until the live run has read the stream
    let out = dir.join(format!("live_{mode}.mha"));
    let connect = format!("127.0.0.1:{port}");
    let mut args = vec![
        "live",
        "--connect",
        &connect,
        "--config",
        config.to_str().unwrap(),
        "--output",
        out.to_str().unwrap(),
        "--frames",
        "21",
        "--seconds",
        "120",
        "--backend",
        "cpu",
    ];
    args.extend_from_slice(extra);
    let report = marus_succeeds(&args);
    (volume(&out), report)
}

/// `marus compound`'s pipeline on the file's frames with each `ImageToReference` rounded the way it travels
/// as `Image_Reference`: pyigtl casts the matrix to f32, computes the centre from it, sends f32; the
/// receiver rebuilds the pixel matrix from that ([`ImageMatrix::world_from_ijk`]).
fn compound_wire_rounded_frames() -> Volume {
    let plus = shared_plus();
    let sequence = read_sequence(&plus.join("SpinePhantomFreehand.igs.mha"), &ReadLimits::default()).unwrap();
    let config = read_plus_config(
        &plus.join("config/PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml"),
    )
    .unwrap();
    let mut frames = frames_from_sequence(&sequence, Some(&config), "ImageToReference").unwrap();
    for f in &mut frames {
        let (w, h) = (f.image.width(), f.image.height());
        let m32 = f.reference_from_image.map(|v| f64::from(v as f32));
        let centre = m32 * Vector4::new((f64::from(w) - 1.0) / 2.0, (f64::from(h) - 1.0) / 2.0, 0.0, 1.0);
        let col = |c: usize| [m32[(0, c)] as f32, m32[(1, c)] as f32, m32[(2, c)] as f32];
        let wire = ImageMatrix {
            i_mm: col(0),
            j_mm: col(1),
            k_mm: col(2),
            centre_mm: [centre.x as f32, centre.y as f32, centre.z as f32],
        };
        f.reference_from_image = wire.world_from_ijk([w as u16, h as u16, 1]);
    }
    let reconstruction = config.reconstruction.unwrap();
    let compound_config = CompoundConfig::from_plus(&reconstruction).unwrap();
    let GeometrySpec::Auto {
        spacing_mm,
        recompute_spacing_z,
    } = plus_geometry(&reconstruction, false).unwrap()
    else {
        panic!("the NN_MEAN config has an automatic extent")
    };
    let geometry = plus_auto_geometry(
        &frames,
        spacing_mm,
        compound_config.mask.effective_clip(),
        recompute_spacing_z,
    )
    .unwrap();
    let options = CompounderOptions {
        backend: BackendChoice::Cpu,
        ..CompounderOptions::default()
    };
    let mut compounder = Compounder::new(geometry, compound_config, options).unwrap();
    for f in &frames {
        compounder.add_frame(f).unwrap();
    }
    compounder.snapshot().unwrap()
}

/// (voxels that differ, largest difference in grey levels).
fn compare(a: &Volume, b: &Volume) -> (usize, u8) {
    assert_eq!(a.geometry.dims, b.geometry.dims, "dimensions");
    let origin_error = (a.geometry.origin_mm - b.geometry.origin_mm).norm();
    assert!(origin_error < 1e-3, "origins differ by {origin_error} mm");
    assert!((a.geometry.spacing_mm - b.geometry.spacing_mm).norm() < 1e-9);
    voxel_difference(a, b)
}

#[test]
fn live_image_reference_stream_matches_marus_compound() {
    let dir = tempfile::tempdir().unwrap();
    let reference = compound_reference(dir.path());
    let (volume, report) = live(dir.path(), "embedded", &[]);
    assert!(report.contains("received 21 frames"), "{report}");
    assert!(report.contains("lost 0 frames"), "{report}");
    let (differ, worst) = compare(&volume, &reference);
    let fraction = differ as f64 / volume.voxels.len() as f64;
    println!(
        "Image_Reference: {differ} of {} voxels differ (max {worst} grey levels)",
        volume.voxels.len()
    );
    assert!(
        fraction < 1e-3,
        "{differ} voxels ({:.4} %) differ",
        fraction * 100.0
    );
    // On the frames as they were received (f32 poses), the live volume is byte for byte the offline one.
    let same_frames = compound_wire_rounded_frames();
    assert_eq!(
        compare(&volume, &same_frames),
        (0, 0),
        "live vs offline compounding of the received frames"
    );
}

/// `marus live --serve` with 16 untrusted viewers connected throughout (`support::untrusted_viewers`:
/// readers, viewers that never read, garbage senders, viewers hanging up mid-answer): every frame is
/// received and the volume is byte for byte the offline compounding of the received frames, as without
/// viewers; the readers were sent volumes.
#[test]
fn live_serving_sixteen_untrusted_viewers_writes_the_same_volume() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    use support::untrusted_viewers::{self, Viewer};

    let dir = tempfile::tempdir().unwrap();
    let serve = free_port();
    let stop = Arc::new(AtomicBool::new(false));
    // They retry until the server listens.
    let viewers = untrusted_viewers::start(([127, 0, 0, 1], serve).into(), &stop);
    let (volume, report) = live(dir.path(), "embedded", &["--serve", &serve.to_string()]);
    stop.store(true, Ordering::SeqCst);
    assert!(report.contains("received 21 frames"), "{report}");
    assert!(report.contains("lost 0 frames"), "{report}");
    assert_eq!(
        compare(&volume, &compound_wire_rounded_frames()),
        (0, 0),
        "served live vs offline compounding of the received frames"
    );
    for viewer in viewers {
        let (kind, read) = viewer.join().unwrap();
        println!("{kind:?} read {read} bytes");
        if kind == Viewer::Reader {
            assert!(
                read as usize > volume.voxels.len(),
                "a reader got only {read} bytes"
            );
        }
    }
}

#[test]
fn live_transform_streams_match_marus_compound_and_serve_slicer() {
    let dir = tempfile::tempdir().unwrap();
    let reference = compound_reference(dir.path());
    let serve = free_port();
    let serve_arg = serve.to_string();
    let viewer = std::thread::spawn(move || {
        let peer = Peer::pyigtl("watch-client", serve, &["1"]);
        let seen = peer.wait_for("received");
        (
            seen["device"].as_str().unwrap_or_default().to_owned(),
            seen["crc_ok"].as_bool(),
        )
    });
    let (volume, report) = live(
        dir.path(),
        "transforms",
        &[
            "--image-device",
            "Image_Image",
            "--transform-device",
            "ProbeToTracker",
            "--reference-device",
            "ReferenceToTracker",
            "--serve",
            &serve_arg,
        ],
    );
    assert!(report.contains("received 21 frames"), "{report}");
    let (differ, worst) = compare(&volume, &reference);
    let fraction = differ as f64 / volume.voxels.len() as f64;
    println!(
        "TRANSFORMs: {differ} of {} voxels differ (max {worst} grey levels)",
        volume.voxels.len()
    );
    assert!(
        fraction < 1e-3,
        "{differ} voxels ({:.4} %) differ",
        fraction * 100.0
    );
    let (device, crc_ok) = viewer.join().unwrap();
    assert!(
        device == "marus_slice" || device == "marus_volume",
        "served {device:?}"
    );
    assert_eq!(crc_ok, Some(true));
}

/// `marus live --check` against a PLUS Server that sends `Image_Image` with TRANSFORMs: it lists each
/// message type and device name with its count, and fails naming the IMAGE device that did arrive when
/// the expected one (`Image_Reference` by default) did not; with `--image-device Image_Image` it passes.
#[test]
fn check_lists_what_the_sender_sends_and_names_the_missing_image_device() {
    let run_check = |extra: &[&str]| {
        let (peer, port) = play("transforms");
        let connect = format!("127.0.0.1:{port}");
        // All 21 frames (0.5 s at 40 Hz) arrive well within the 6 s the check listens.
        let mut args = vec!["live", "--check", "--connect", &connect, "--seconds", "6"];
        args.extend_from_slice(extra);
        let out = marus(&args);
        peer.wait_for("done");
        let stdout = String::from_utf8_lossy(&out.stdout).to_string();
        (
            out.status.success(),
            stdout,
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    let (ok, stdout, stderr) = run_check(&[]);
    assert!(!ok, "no Image_Reference came, yet the check passed:\n{stdout}");
    let images = stdout
        .lines()
        .find(|l| l.trim_start().starts_with("IMAGE") && l.contains("`Image_Image`"))
        .unwrap_or_else(|| panic!("the IMAGE device is listed:\n{stdout}"));
    assert!(
        images.contains(" 21 messages") && images.contains("820x616x1"),
        "{images}"
    );
    assert!(
        stdout
            .lines()
            .any(|l| l.contains("TRANSFORM") && l.contains("`ProbeToTracker`") && l.contains(" 21 messages")),
        "{stdout}"
    );
    assert!(
        stderr.contains("no IMAGE from `Image_Reference`") && stderr.contains("`Image_Image`"),
        "{stderr}"
    );
    let (ok, stdout, stderr) = run_check(&["--image-device", "Image_Image"]);
    assert!(ok, "{stdout}\n{stderr}");
    assert!(
        stdout.contains("IMAGE device `Image_Image` (what marus live would use): 21 messages"),
        "{stdout}"
    );
}

/// A peer that answers every connection with `bytes` and hangs up a little later.
fn peer_sending(bytes: Vec<u8>) -> u16 {
    use std::io::Write as _;
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    std::thread::spawn(move || {
        for mut stream in listener.incoming().flatten() {
            let _ = stream.write_all(&bytes);
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    });
    port
}

/// A well-formed message of `type_name` with `body`, as raw bytes.
fn raw_message(type_name: &str, body: &[u8]) -> Vec<u8> {
    use marus_drivers::igtl::{Header, IgtlTimestamp, crc64};
    let header = Header {
        version: 1,
        type_name: type_name.to_owned(),
        device_name: "Image_Reference".to_owned(),
        timestamp: IgtlTimestamp::UNSET,
        body_size: body.len() as u64,
        crc: crc64(body),
    };
    let mut bytes = header.encode().unwrap().to_vec();
    bytes.extend_from_slice(body);
    bytes
}

/// `marus live` against `port` with a 60 s budget: it must fail; returns what it said and how long it took.
fn live_fails_against(port: u16, dir: &Path) -> (String, std::time::Duration) {
    let started = std::time::Instant::now();
    let out = marus(&[
        "live",
        "--connect",
        &format!("127.0.0.1:{port}"),
        "--seconds",
        "60",
        "--backend",
        "cpu",
        "--output",
        dir.join("live.mha").to_str().unwrap(),
    ]);
    let text = printed(&out);
    assert!(
        !out.status.success(),
        "marus live succeeded against garbage:\n{text}"
    );
    (text, started.elapsed())
}

#[test]
fn live_names_what_a_garbage_peer_sends_instead_of_waiting_out_its_time() {
    let dir = support::temp_dir("marus-live-garbage");
    let mut four_gib_claim = raw_message("IMAGE", &[]);
    four_gib_claim[42..50].copy_from_slice(&(4u64 << 30).to_be_bytes());
    let mut wrong_crc = raw_message("STRING", b"\x00\x03\x00\x05hello");
    wrong_crc[57] ^= 0xff;
    let cut_header = raw_message("STRING", b"\x00\x03\x00\x05hello")[..30].to_vec();
    // A fixed pseudo-random byte string (xorshift), so that a failure can be reproduced.
    let mut x = 0x2545_f491_4f6c_dd1d_u64;
    let random: Vec<u8> = (0..512)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 24) as u8
        })
        .collect();
    let cases = [
        (
            "a 4 GiB body claim",
            four_gib_claim,
            "announces a 4294967296-byte body, over the cap",
        ),
        ("wrong CRCs", wrong_crc.repeat(8), "CRC mismatch"),
        ("a cut header", cut_header, "closed after 30 of 58 bytes"),
        ("random bytes", random, "sent no well-formed OpenIGTLink message"),
    ];
    for (what, bytes, said) in cases {
        let port = peer_sending(bytes);
        let (text, took) = live_fails_against(port, dir.path());
        assert!(
            text.contains("sent no well-formed OpenIGTLink message") && text.contains(said),
            "{what}: marus live said\n{text}"
        );
        // The budget was 60 s: the peer was judged on what it sent, not on the clock.
        assert!(took.as_secs_f64() < 30.0, "{what}: {took:?}");
        assert!(
            !dir.path().join("live.mha").exists(),
            "{what}: a volume was written"
        );
    }
}

#[test]
fn live_says_what_arrived_when_a_peer_sends_only_messages_it_cannot_use() {
    let dir = support::temp_dir("marus-live-unknown");
    let port = peer_sending(raw_message("FOOBAR", b"what is this").repeat(20));
    let out = marus(&[
        "live",
        "--connect",
        &format!("127.0.0.1:{port}"),
        "--seconds",
        "2",
        "--backend",
        "cpu",
        "--output",
        dir.path().join("live.mha").to_str().unwrap(),
    ]);
    let text = printed(&out);
    assert!(!out.status.success(), "{text}");
    // Every connection gets 20 messages; at least one connection was made in 2 s.
    let received: u64 = text
        .split("well-formed message(s)")
        .next()
        .and_then(|head| head.rsplit(' ').nth(1))
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count of well-formed messages in\n{text}"));
    assert!(received >= 20, "{received} well-formed messages counted:\n{text}");
    assert!(text.contains("no frame arrived from"), "{text}");
}
