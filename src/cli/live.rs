//! `marus live`: compound a PLUS Server / SUPRA-style OpenIGTLink stream as it arrives, optionally serve
//! the growing volume and the current slice to 3D Slicer, and write the volume at the end.
//!
//! ```text
//!  --connect --> IgtlUltrasoundSource (Image_Reference, or IMAGE + TRANSFORMs paired by timestamp)
//!       --> TrackedFrame --> GrowingVolume (engine, add as frames arrive) --> OUT.mha
//!                                 \--slice (<= 30 Hz), snapshot every 0.5 s--> SlicerServer (--serve PORT)
//! ```
//!
//! Extent: the engine's `GrowingVolume` compounds into the config's explicit box, or, with PLUS's
//! automatic extent (the default), into a working volume that grows with the frames, and at the end
//! compounds the kept frames once into the exact PLUS extent: OUT.mha is then byte for byte what
//! `marus compound` makes of the same frames.
//!
//! Nothing is lost silently: messages that arrive while the receive queue is full, images without a pose
//! within the pairing tolerance, unusable images and IMAGEs from another device name than the expected
//! one are counted and reported (and the run fails if any frame was lost that way, unless
//! `--allow-drops`).
//!
//! SIGINT or SIGTERM ends the run early: the frames received so far are compounded and written, and the
//! process exits with 128 + the signal's number (a second signal quits at once).
//!
//! `--check` is the bring-up check of a sender (SUPRA or PLUS Server): it lists every message type and
//! device name that arrives within `--seconds`, with counts, rates and image geometry, and says whether
//! the IMAGE device marus would use is among them. It compounds and writes nothing.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use marus::live::LiveCompounding;
use marus_drivers::igtl::{
    ClientOptions, IgtlUltrasoundSource, PoseSource, ProbeCalibration, SlicerOptions, SlicerServer,
    UltrasoundStreamConfig,
};
use marus_drivers::{Clock, SystemClock, UltrasoundSource};
use marus_engine::TrackedFrame;
use marus_engine::compound::{BackendChoice, CompounderOptions, GrowingVolume, PlusFileReconstruction};
use marus_engine::io::{TransformName, VolumeWriteOptions, write_volume};

use crate::cli::compound::reconstruction;

/// `marus live --connect HOST:PORT --output OUT.mha (--frames N | --seconds S) ...`
#[derive(clap::Args, Debug)]
#[command(group(clap::ArgGroup::new("stop").required(true).multiple(true).args(["frames", "seconds"])))]
pub struct LiveArgs {
    /// The PLUS Server / SUPRA OpenIGTLink server, `host:port`.
    #[arg(long)]
    pub connect: String,
    /// Only list what the sender sends (message types, device names, counts, rates, image sizes) for
    /// `--seconds`, then exit: the bring-up check. Compounds and writes nothing.
    #[arg(long)]
    pub check: bool,
    /// Device name of the IMAGE stream (default `Image_Reference`, PLUS's image with `ImageToReference`).
    #[arg(long)]
    pub image_device: Option<String>,
    /// Device name of a ProbeToTracker-style TRANSFORM to pair with the images (instead of the pose
    /// embedded in the IMAGE); needs the config's `ImageToProbe`.
    #[arg(long)]
    pub transform_device: Option<String>,
    /// With `--transform-device`: the ReferenceToTracker-style TRANSFORM (absent: compound in the tracker frame).
    #[arg(long)]
    pub reference_device: Option<String>,
    /// PLUS XML configuration (`CoordinateDefinitions` `ImageToProbe` + `VolumeReconstruction`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output volume (`.mha`, `.mhd` or `.nrrd`).
    #[arg(long, required_unless_present = "check")]
    pub output: Option<PathBuf>,
    /// Isotropic voxel spacing, mm.
    #[arg(long)]
    pub spacing: Option<f64>,
    /// auto | gpu | cpu
    #[arg(long, default_value = "auto")]
    pub backend: String,
    /// Serve the growing volume and the current slice to 3D Slicer on this port.
    #[arg(long)]
    pub serve: Option<u16>,
    /// Stop after this many frames.
    #[arg(long)]
    pub frames: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Largest time difference between an image and a transform used for it, ms.
    #[arg(long, default_value_t = 50.0)]
    pub pairing_tolerance_ms: f64,
    /// Write the volume even if frames were lost (dropped, unpaired or unusable).
    #[arg(long)]
    pub allow_drops: bool,
}

fn stream_config(
    args: &LiveArgs,
    plus: Option<&marus_engine::io::PlusConfig>,
) -> anyhow::Result<UltrasoundStreamConfig> {
    let image_to_probe = plus.and_then(|p| {
        p.transforms
            .iter()
            .find(|t| t.name == TransformName::new("Image", "Probe"))
            .map(|t| t.matrix)
    });
    let mut config = match &args.transform_device {
        None => UltrasoundStreamConfig::plus_image_reference(&args.connect),
        Some(probe) => {
            let Some(image_to_probe) = image_to_probe else {
                bail!(
                    "--transform-device needs the ImageToProbe calibration: give --config with an Image->Probe transform"
                );
            };
            let mut c = UltrasoundStreamConfig::plus_transforms(
                &args.connect,
                args.image_device
                    .as_deref()
                    .unwrap_or(marus_drivers::igtl::device_names::PLUS_IMAGE_IMAGE),
                image_to_probe,
            );
            c.pose = PoseSource::Transforms {
                probe_to_tracker: probe.clone(),
                reference_to_tracker: args.reference_device.clone(),
                tolerance_s: args.pairing_tolerance_ms / 1e3,
            };
            c
        }
    };
    if let Some(device) = &args.image_device {
        config.image_device = Some(device.clone());
    }
    if let Some(m) = image_to_probe {
        config.calibration = ProbeCalibration::Matrix(m);
    }
    // Frames are held while compounding catches up; a deeper queue than the default rides out a rebuild.
    config.client = ClientOptions {
        queue_capacity: 4096,
        ..ClientOptions::default()
    };
    Ok(config)
}

pub fn run(args: &LiveArgs) -> anyhow::Result<()> {
    if args.check {
        return check(args);
    }
    let Some(output) = args.output.as_ref() else {
        bail!("--output is required (unless --check)");
    };
    let backend = BackendChoice::parse(&args.backend)
        .with_context(|| format!("--backend {:?}: expected auto, gpu or cpu", args.backend))?;
    let PlusFileReconstruction { plus, config, spec } =
        reconstruction(args.config.as_deref(), None, None, None, false, args.spacing)?;
    let options = CompounderOptions {
        backend,
        ..CompounderOptions::default()
    };
    let clock: Arc<dyn Clock> = Arc::new(SystemClock::new());
    let stream = stream_config(args, plus.as_ref())?;
    let source_config_device = stream.image_device.clone();
    let mut source = IgtlUltrasoundSource::connect(stream, Arc::clone(&clock));
    let slicer = args
        .serve
        .map(|port| SlicerServer::bind(&format!("0.0.0.0:{port}"), SlicerOptions::default()))
        .transpose()
        .context("starting the 3D Slicer server (--serve)")?;
    let mut live = LiveCompounding::new(GrowingVolume::new(config, options, spec), slicer);
    let stop = marus::interrupt::stop_on_signals().context("installing the SIGINT/SIGTERM handler")?;
    // No robot here: a second signal has no stop command to wait for.
    stop.note_stop_sent();

    let started = Instant::now();
    let mut received = 0u64;
    let mut first_frame_at = None;
    let done = |received: u64, started: Instant| {
        stop.requested_by().is_some()
            || args.frames.is_some_and(|n| received >= n)
            || args.seconds.is_some_and(|s| started.elapsed().as_secs_f64() >= s)
    };
    let mut told_unexpected = false;
    while !done(received, started) {
        let frames = source.poll()?;
        if frames.is_empty() {
            std::thread::sleep(Duration::from_millis(2));
        }
        // A peer that answers with nothing but garbage will not get better: say what it sends now
        // instead of waiting out --seconds.
        if received == 0
            && let Some(problem) = source.unusable_peer()
        {
            bail!("{problem}");
        }
        // Said at once, not only at the end: with the wrong name the stream looks healthy (TRANSFORMs
        // keep arriving) while no frame is ever compounded.
        if !told_unexpected
            && received == 0
            && let Some((device, _)) = source.unexpected_image_devices().first()
        {
            told_unexpected = true;
            eprintln!(
                "warning: IMAGE messages arrive from `{device}`, not `{}`: none is used (--image-device {device} \
                 takes them)",
                source_config_device.as_deref().unwrap_or_default()
            );
        }
        for stamped in frames {
            if done(received, started) {
                break;
            }
            let Some(reference_from_image) = stamped.value.reference_from_image else {
                bail!(
                    "{}: the stream carries no pose (a SUPRA-style stream is tracked by the robot); \
                     use PLUS Server's Image_Reference or --transform-device",
                    source.name()
                );
            };
            first_frame_at.get_or_insert_with(Instant::now);
            received += 1;
            live.add(TrackedFrame::new(
                stamped.value.image,
                reference_from_image,
                stamped.time_s,
            ))?;
        }
        live.serve(clock.now_s())?;
    }
    // What arrived after the stop condition is not compounded, but it is not "lost" either.
    let stats = source.stats();
    let lost = source.dropped_frames();
    let rebuilds = live.rebuilds();
    let live_seconds = first_frame_at.map_or(0.0, |t| t.elapsed().as_secs_f64());
    if received == 0
        && let Some(by) = stop.requested_by()
    {
        eprintln!("interrupted by {by} before any frame arrived: nothing written");
        std::process::exit(stop.exit_code().unwrap_or(1));
    }
    if received == 0 {
        let s = source.stats();
        bail!(
            "no frame arrived from {} in {:.1} s: {} connection(s), {} well-formed message(s) ({} IMAGE from \
             other devices, {} unusable images), {} rejected; last problem: {}",
            args.connect,
            started.elapsed().as_secs_f64(),
            s.connections,
            s.messages_received,
            s.images_from_other_devices,
            s.frames_unusable,
            s.messages_rejected,
            source.last_problem().unwrap_or("none")
        );
    }
    let finish_started = Instant::now();
    let (result, _slicer) = live.finish(clock.now_s())?;
    let volume = &result.volume;
    write_volume(output, volume, VolumeWriteOptions::default())
        .with_context(|| format!("writing {}", output.display()))?;

    let g = &volume.geometry;
    println!(
        "received {received} frames in {live_seconds:.2} s over {} connection(s); compounded {} ({} invalid, {} outside)",
        stats.connections,
        result.stats.frames_accepted - result.stats.frames_outside,
        result.stats.frames_skipped,
        result.stats.frames_outside,
    );
    println!(
        "lost {lost} frames: {} messages dropped (receive queue full: compounding too slow), {} images without a pose \
         within {} ms, {} unusable images; {} messages rejected (CRC/malformed)",
        stats.messages_dropped,
        stats.frames_unpaired,
        args.pairing_tolerance_ms,
        stats.frames_unusable,
        stats.messages_rejected
    );
    println!(
        "working volume rebuilt {rebuilds} time(s); final pass {:.2} s; volume {}x{}x{} voxels of {:.3} mm, origin ({:.4}, {:.4}, {:.4}) mm -> {}",
        finish_started.elapsed().as_secs_f64(),
        g.dims[0],
        g.dims[1],
        g.dims[2],
        g.spacing_mm[0],
        g.origin_mm[0],
        g.origin_mm[1],
        g.origin_mm[2],
        output.display()
    );
    for (device, count) in source.unexpected_image_devices() {
        let expected = source_config_device.as_deref().unwrap_or_default();
        println!("warning: {count} IMAGE messages from `{device}`, expected `{expected}` (not used)");
    }
    if let Some(problem) = source.last_problem() {
        println!("last stream problem: {problem}");
    }
    if let Some(by) = stop.requested_by() {
        println!("interrupted by {by}: the volume holds the frames received until then");
        std::process::exit(stop.exit_code().unwrap_or(1));
    }
    if lost > 0 && !args.allow_drops {
        bail!(
            "{lost} frames were lost (see above); the volume was written, rerun with --allow-drops to accept that"
        );
    }
    Ok(())
}

/// What `--check` saw of one (message type, device name).
#[derive(Default)]
struct Seen {
    count: u64,
    first: Option<Instant>,
    last: Option<Instant>,
    /// IMAGE: size, scalar type, spacing of the newest one.
    image: Option<String>,
}

/// `marus live --check`: lists what the sender sends (see the module docs).
fn check(args: &LiveArgs) -> anyhow::Result<()> {
    use marus_drivers::igtl::{ClientEvent, Content, IgtlClient, device_names};
    let seconds = args.seconds.unwrap_or(5.0);
    let expected = args.image_device.clone().unwrap_or_else(|| {
        if args.transform_device.is_some() {
            device_names::PLUS_IMAGE_IMAGE.to_owned()
        } else {
            device_names::PLUS_IMAGE_REFERENCE.to_owned()
        }
    });
    let client = IgtlClient::spawn(&args.connect, ClientOptions::default());
    let mut seen: std::collections::BTreeMap<(String, String), Seen> = std::collections::BTreeMap::new();
    let mut problems: Vec<String> = Vec::new();
    let mut connections = 0;
    let started = Instant::now();
    let images = |seen: &std::collections::BTreeMap<(String, String), Seen>| {
        seen.iter()
            .filter(|((kind, _), _)| kind == "IMAGE")
            .map(|(_, s)| s.count)
            .sum::<u64>()
    };
    while started.elapsed().as_secs_f64() < seconds && args.frames.is_none_or(|n| images(&seen) < n) {
        let Some(event) = client.recv_timeout(Duration::from_millis(50)) else {
            continue;
        };
        match event {
            ClientEvent::Message { message, arrival } => {
                let entry = seen
                    .entry((message.content.type_name(), message.device_name.clone()))
                    .or_default();
                entry.count += 1;
                entry.first.get_or_insert(arrival);
                entry.last = Some(arrival);
                if let Content::Image(image) = &message.content {
                    let s = image.matrix.spacing_mm();
                    entry.image = Some(format!(
                        "{}x{}x{} {:?} x{}, spacing {:.4} x {:.4} mm",
                        image.size[0],
                        image.size[1],
                        image.size[2],
                        image.scalar_type,
                        image.components,
                        s[0],
                        s[1]
                    ));
                }
            }
            ClientEvent::Connected { count } => connections = count,
            ClientEvent::Rejected(e) => problems.push(format!("rejected: {e}")),
            ClientEvent::Disconnected(e) => problems.push(format!("disconnected: {e}")),
        }
    }
    println!(
        "{}: {connections} connection(s) in {:.1} s",
        args.connect,
        started.elapsed().as_secs_f64()
    );
    if seen.is_empty() {
        println!("  nothing received");
    }
    for ((kind, device), s) in &seen {
        let span_s = match (s.first, s.last) {
            (Some(a), Some(b)) => b.duration_since(a).as_secs_f64(),
            _ => 0.0,
        };
        let rate = if s.count > 1 && span_s > 0.0 {
            format!("{:.1} Hz", (s.count - 1) as f64 / span_s)
        } else {
            "-".to_owned()
        };
        println!(
            "  {kind:<10} {:<24} {:>7} messages  {rate:>9}  {}",
            format!("`{device}`"),
            s.count,
            s.image.as_deref().unwrap_or("")
        );
    }
    for problem in problems.iter().take(5) {
        println!("  {problem}");
    }
    let expected_count = seen
        .get(&("IMAGE".to_owned(), expected.clone()))
        .map_or(0, |s| s.count);
    if expected_count > 0 {
        println!("IMAGE device `{expected}` (what marus live would use): {expected_count} messages");
        Ok(())
    } else {
        let others: Vec<String> = seen
            .keys()
            .filter(|(kind, _)| kind == "IMAGE")
            .map(|(_, device)| format!("`{device}`"))
            .collect();
        bail!(
            "no IMAGE from `{expected}` (what marus live would use){}",
            if others.is_empty() {
                String::new()
            } else {
                format!(
                    ": IMAGEs came from {} (choose one with --image-device)",
                    others.join(", ")
                )
            }
        )
    }
}
