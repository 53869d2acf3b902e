//! `marus compound`: tracked sequence -> volume, with PLUS config semantics.
//!
//! Without `--config` the per-frame `ImageToReferenceTransform` (or the transform named by
//! `--image-to-reference`) places each frame; with `--config` the config's `CoordinateDefinitions`
//! complete the transform chain and its `VolumeReconstruction` parameters apply, each flag overriding
//! its PLUS counterpart. The output extent is PLUS's automatic one (as PLUS's `VolumeReconstructor`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use marus::vessel::{FrameLabeller, SegmenterChoice, compound_labels, thresholded};
use marus_engine::compound::{
    Accumulation, BackendChoice, CompoundConfig, CompoundJob, CompoundTimings, CompounderOptions,
    Compounding, Method, PlusFileReconstruction, ReconstructionOverrides, compound_job,
    reconstruction_from_file,
};
use marus_engine::io::{
    ReadLimits, UsImageOrientation, VolumeWriteOptions, frames_from_sequence, read_sequence, write_mesh,
    write_volume,
};
use marus_engine::surface::isosurface;
use marus_engine::{GrayImage, TrackedFrame, VolumeGeometry};

/// `marus compound --input SEQ [--config PLUS.xml] [--image-to-reference NAME] --output OUT.(mha|nrrd) ...`
#[derive(clap::Args, Debug)]
pub struct CompoundArgs {
    /// Tracked sequence (`.igs.mha`, `.mha`, `.mhd`).
    #[arg(long)]
    pub input: PathBuf,
    /// PLUS XML configuration (`CoordinateDefinitions` + `VolumeReconstruction`); flags override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Name of the image-to-reference transform (default `ImageToReference`).
    #[arg(long)]
    pub image_to_reference: Option<String>,
    /// Output volume (`.mha`, `.mhd` or `.nrrd`).
    #[arg(long)]
    pub output: PathBuf,
    /// Isotropic voxel spacing, mm.
    #[arg(long)]
    pub spacing: Option<f64>,
    /// pnn | linear | vnn
    #[arg(long)]
    pub method: Option<String>,
    /// mean | max | latest
    #[arg(long)]
    pub compounding: Option<String>,
    /// Fill holes after splatting.
    #[arg(long)]
    pub fill_holes: bool,
    /// How MEAN accumulates: `plus` (PLUS's running mean, rounded at every step: PLUS's bytes) or
    /// `order-free` (the true weighted mean from integer sums). Default: `plus` with `--config`, else
    /// `order-free`.
    #[arg(long)]
    pub accumulation: Option<String>,
    /// auto | gpu | cpu
    #[arg(long, default_value = "auto")]
    pub backend: String,
    /// Also a label volume of the vessel's lumen (`.mha`, `.mhd` or `.nrrd`): each frame's lumen mask
    /// compounded with the frame's pose onto the output volume's grid (per voxel the fraction of the
    /// frames that saw lumen there, 0-255), and beside it `<name>_label.<ext>` (1 where that fraction is
    /// at least half). The masks are segmented from the frames, or read from `--masks`.
    #[arg(long, value_name = "LABELS")]
    pub labels: Option<PathBuf>,
    /// The frames' masks as a sequence in PLUS layout (one image per frame of `--input`, in its order,
    /// the same size), instead of segmenting the frames: a label map (values 0/1) or a probability
    /// (0-255). Their poses are those of `--input`'s frames. Needs `--labels`.
    #[arg(long, requires = "labels", value_name = "MASKS")]
    pub masks: Option<PathBuf>,
    /// Segment the frames with a learned model, an ONNX file (a U-Net: input `[1, 1, H, W]` grey / 255,
    /// output the lumen probability or logit per pixel; marus built with `--features onnx`) instead of
    /// the classical segmenter. Needs `--labels`.
    #[arg(long, requires = "labels", conflicts_with = "masks", value_name = "UNET.onnx")]
    pub model: Option<PathBuf>,
    /// The surface of the lumen (the label volume's isosurface at half): `.vtk`, `.stl` or `.ply`, in
    /// reference mm. Needs `--labels`.
    #[arg(long, requires = "labels", value_name = "MESH")]
    pub surface: Option<PathBuf>,
}

/// Reads `config_path` (if any) and applies the flags, each overriding its PLUS counterpart. Shared
/// with `marus live`.
pub(crate) fn reconstruction(
    config_path: Option<&Path>,
    method: Option<&str>,
    compounding: Option<&str>,
    accumulation: Option<&str>,
    fill_holes: bool,
    spacing: Option<f64>,
) -> anyhow::Result<PlusFileReconstruction> {
    let overrides = ReconstructionOverrides {
        method: method
            .map(|m| Method::parse(m).with_context(|| format!("--method {m:?}: expected pnn, linear or vnn")))
            .transpose()?,
        compounding: compounding
            .map(|c| {
                Compounding::parse(c)
                    .with_context(|| format!("--compounding {c:?}: expected mean, max or latest"))
            })
            .transpose()?,
        accumulation: accumulation
            .map(|a| {
                Accumulation::parse(a)
                    .with_context(|| format!("--accumulation {a:?}: expected plus or order-free"))
            })
            .transpose()?,
        fill_holes,
        spacing_mm: spacing,
    };
    Ok(reconstruction_from_file(config_path, &overrides)?)
}

pub fn run(args: &CompoundArgs) -> anyhow::Result<()> {
    let backend = BackendChoice::parse(&args.backend)
        .with_context(|| format!("--backend {:?}: expected auto, gpu or cpu", args.backend))?;
    let PlusFileReconstruction { plus, config, spec } = reconstruction(
        args.config.as_deref(),
        args.method.as_deref(),
        args.compounding.as_deref(),
        args.accumulation.as_deref(),
        args.fill_holes,
        args.spacing,
    )?;

    // A model is loaded before the sequence is read, so that a wrong file fails at once.
    let labeller = match (&args.labels, &args.masks) {
        (Some(_), None) => Some(FrameLabeller::new(&SegmenterChoice::from_model(
            args.model.as_deref(),
        ))?),
        _ => None,
    };

    let started = Instant::now();
    let sequence = read_sequence(&args.input, &ReadLimits::default())
        .with_context(|| format!("reading sequence {}", args.input.display()))?;
    let transform = args.image_to_reference.as_deref().unwrap_or("ImageToReference");
    let frames = frames_from_sequence(&sequence, plus.as_ref(), transform)
        .with_context(|| format!("placing the frames of {} with {transform}", args.input.display()))?;
    drop(sequence);
    // Given masks are read before compounding, so that a bad mask sequence fails before any volume
    // is written.
    let masks = match (&args.labels, &args.masks, labeller) {
        (Some(_), Some(path), _) => Some(Masks::Given {
            images: read_masks(path, &frames)?,
            path,
        }),
        (Some(_), None, Some(labeller)) => Some(Masks::Segmented(Box::new(labeller))),
        _ => None,
    };

    let options = CompounderOptions {
        backend,
        ..CompounderOptions::default()
    };
    let bar = indicatif::ProgressBar::new(frames.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames ({per_sec}, eta {eta})")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let job = CompoundJob::new(&config, &spec, &options);
    let prepared = started.elapsed().as_secs_f64();
    let result = compound_job(&frames[..], &job, |done, _| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    let CompoundTimings {
        setup_s,
        insert_s,
        fill_s,
    } = result.timings;
    let seconds = insert_s + fill_s;
    let volume = &result.volume;
    let write_started = Instant::now();
    write_volume(&args.output, volume, VolumeWriteOptions::default())
        .with_context(|| format!("writing {}", args.output.display()))?;
    let write_s = write_started.elapsed().as_secs_f64();

    let stats = &result.stats;
    let used = stats.frames_accepted - stats.frames_outside;
    println!(
        "compounded {used} of {} frames ({} invalid, {} outside the volume, {} left out by SkipInterval)",
        frames.len(),
        stats.frames_skipped,
        stats.frames_outside,
        result.frames_skipped_by_interval
    );
    let g = &volume.geometry;
    println!(
        "volume {}x{}x{} voxels of {:.3}x{:.3}x{:.3} mm, origin ({:.4}, {:.4}, {:.4}) mm -> {}",
        g.dims[0],
        g.dims[1],
        g.dims[2],
        g.spacing_mm[0],
        g.spacing_mm[1],
        g.spacing_mm[2],
        g.origin_mm[0],
        g.origin_mm[1],
        g.origin_mm[2],
        args.output.display()
    );
    println!(
        "method {}, compounding {} ({} accumulation), hole filling {}, {}",
        config.method.name(),
        config.compounding.name(),
        config.accumulation.name(),
        if config.hole_filling.is_empty() {
            "off".to_string()
        } else {
            format!("{:?}", config.hole_filling)
        },
        result.backend
    );
    if stats.gathered_splats > 0 {
        // The GPU's slower PLUS-mode path: worth knowing when timing a GPU run.
        println!(
            "{} frame splats took the GPU's leader gather (their contribution lists do not fit a binding, or could exceed a software adapter's loop cap)",
            stats.gathered_splats
        );
    }
    println!(
        "{:.1} frames/s compounding ({seconds:.2} s), {:.2} s in total",
        stats.frames_accepted as f64 / seconds.max(1e-9),
        started.elapsed().as_secs_f64()
    );
    if let (Some(labels_path), Some(masks)) = (&args.labels, masks) {
        write_labels(
            args,
            labels_path,
            masks,
            &frames,
            &volume.geometry,
            &config,
            &options,
        )?;
    }
    // One line for scripts (scripts/bench-vs-plus.sh): reading, placing and allocating; frame insertion (every frame compounded, the
    // backend idle), hole filling and read-back (the snapshot), the file write, and all of it.
    println!(
        "timing: prepare_s={:.6} insert_s={insert_s:.6} fill_s={fill_s:.6} write_s={write_s:.6} total_s={:.6}",
        prepared + setup_s,
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Where the masks of `--labels` come from.
enum Masks<'a> {
    /// Segmented from the frames.
    Segmented(Box<FrameLabeller>),
    /// The sequence of `--masks`, read.
    Given {
        /// One mask per frame.
        images: Vec<GrayImage>,
        /// Where they were read from.
        path: &'a Path,
    },
}

/// `--labels` (with `--surface`): the lumen masks, segmented or read, compounded onto the grey volume's
/// `geometry` and written.
fn write_labels(
    args: &CompoundArgs,
    labels_path: &Path,
    masks: Masks<'_>,
    frames: &[TrackedFrame],
    geometry: &VolumeGeometry,
    config: &CompoundConfig,
    options: &CompounderOptions,
) -> anyhow::Result<()> {
    let started = Instant::now();
    let (masks, source) = match masks {
        Masks::Given { images, path } => (images, format!("masks of {}", path.display())),
        Masks::Segmented(mut labeller) => {
            let masks = frames
                .iter()
                .map(|frame| labeller.label(frame))
                .collect::<Result<Vec<_>, _>>()?;
            let s = labeller.summary();
            (
                masks,
                format!(
                    "lumen found in {} of {} frames (mean confidence {:.2}, {:.2} ms a frame)",
                    s.frames_with_lumen, s.frames, s.mean_confidence, s.ms_per_frame
                ),
            )
        }
    };
    let labels = compound_labels(frames, masks, geometry, config, options)?;
    write_volume(labels_path, &labels, VolumeWriteOptions::default())
        .with_context(|| format!("writing {}", labels_path.display()))?;
    let label_map_path = with_stem_suffix(labels_path, "_label");
    write_volume(
        &label_map_path,
        &thresholded(&labels),
        VolumeWriteOptions::default(),
    )
    .with_context(|| format!("writing {}", label_map_path.display()))?;
    let lumen_voxels = labels.voxels.iter().filter(|&&v| v >= 128).count();
    let voxel_mm3: f64 = geometry.spacing_mm.iter().product();
    println!(
        "labels: {source}; {:.0} mm3 of lumen -> {} and {} ({:.2} s)",
        lumen_voxels as f64 * voxel_mm3,
        labels_path.display(),
        label_map_path.display(),
        started.elapsed().as_secs_f64()
    );
    if let Some(surface_path) = &args.surface {
        let mesh = isosurface(&labels, 127.5);
        write_mesh(surface_path, &mesh, "marus lumen surface")
            .with_context(|| format!("writing {}", surface_path.display()))?;
        println!(
            "surface: {} triangles, {:.0} mm3 enclosed -> {}",
            mesh.triangles.len(),
            mesh.enclosed_volume_mm3(),
            surface_path.display()
        );
    }
    Ok(())
}

/// `path` with `suffix` added to its file stem (`vessel.mha` -> `vessel_label.mha`).
fn with_stem_suffix(path: &Path, suffix: &str) -> PathBuf {
    let stem = path
        .file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    let name = match path.extension() {
        Some(extension) => format!("{stem}{suffix}.{}", extension.to_string_lossy()),
        None => format!("{stem}{suffix}"),
    };
    path.with_file_name(name)
}

/// Frames whose timestamps differ by more than this are not the same frame, s.
const MASK_TIME_TOLERANCE_S: f64 = 1e-3;

/// The masks of `--masks`, one per frame of `frames` (checked: count, size, and the timestamps where
/// both sequences carry them), as 0-255 probabilities: a label map's 1 becomes 255.
fn read_masks(path: &Path, frames: &[TrackedFrame]) -> anyhow::Result<Vec<GrayImage>> {
    let sequence = read_sequence(path, &ReadLimits::default())
        .with_context(|| format!("reading the mask sequence {}", path.display()))?;
    if sequence.orientation != UsImageOrientation::Mf {
        bail!(
            "{}: masks in {} orientation; they must be in MF orientation, as the frames are compounded",
            path.display(),
            sequence.orientation.igsio_name()
        );
    }
    if sequence.frames.len() != frames.len() {
        bail!(
            "{}: {} masks for {} frames of --input: the mask sequence needs one image per frame",
            path.display(),
            sequence.frames.len(),
            frames.len()
        );
    }
    let mut masks = Vec::with_capacity(frames.len());
    for (index, (mask, frame)) in sequence.frames.into_iter().zip(frames).enumerate() {
        let Some(image) = mask.image else {
            bail!("{}: mask {index} has no image data", path.display());
        };
        if (image.width(), image.height()) != (frame.image.width(), frame.image.height()) {
            bail!(
                "{}: mask {index} is {}x{} pixels but its frame is {}x{}",
                path.display(),
                image.width(),
                image.height(),
                frame.image.width(),
                frame.image.height()
            );
        }
        if let Some(t) = mask.timestamp_s
            && (t - frame.timestamp_s).abs() > MASK_TIME_TOLERANCE_S
        {
            bail!(
                "{}: mask {index} is stamped {t:.6} s but its frame {:.6} s: not the same frame",
                path.display(),
                frame.timestamp_s
            );
        }
        masks.push(image);
    }
    // A label map (0/1, as 3D Slicer exports a segmentation) holds lumen where it is 1.
    if masks.iter().all(|m| m.pixels().iter().all(|&v| v <= 1)) {
        for mask in &mut masks {
            let scaled: Vec<u8> = mask.pixels().iter().map(|&v| v * 255).collect();
            *mask = GrayImage::new(mask.width(), mask.height(), scaled)
                .with_context(|| format!("{}: scaling a label map", path.display()))?;
        }
    }
    Ok(masks)
}
