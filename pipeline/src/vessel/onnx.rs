//! The learned lumen segmenter (feature `onnx`): a U-Net the user trained, given as an ONNX file,
//! run on each B-mode frame with tract (pure Rust, no ONNX Runtime library, nothing downloaded: the
//! model is the file passed to [`OnnxSegmenter::load`]).
//!
//! ## The model contract
//! - One input, f32, shape `[1, 1, H, W]` (batch, channel, rows, columns). `H` and `W` are read from
//!   the model: a fixed size (a `dim_value`) makes every frame resized to `W x H` bilinearly before
//!   the model and the output resized back to the frame's size; a dynamic one (a `dim_param` such as
//!   `"H"`, or no value) takes the frame's own rows or columns. Each axis is decided on its own. A
//!   batch of `dim_param` is run as 1. Any other rank, element type or a channel count other than 1
//!   is refused at load time ([`SegmentError::ModelContract`]). A dynamic model must accept the
//!   frame's size (a U-Net with n poolings needs multiples of 2^n: the twin's 150 columns take one);
//!   where it does not, the first frame fails with [`SegmentError::ModelParse`] naming the size, and
//!   a model exported at a fixed size is the remedy. At load time a dynamic axis is checked at 256.
//! - Input scaling: `x = grey * input_scale + input_offset`, grey in 0..=255; by default
//!   `input_scale = 1/255`, `input_offset = 0` (grey / 255, the usual training normalisation).
//! - One output, f32, shape `[1, 1, H, W]`, the input's rows and columns: per pixel, the lumen
//!   probability (a Sigmoid at the end of the network) or its logit (the Sigmoid left to the loss
//!   during training). An output of another rank or more than one channel is refused at load time
//!   where tract can tell the shape, otherwise at the first frame ([`SegmentError::ModelOutput`]).
//!   A probability output outside `[0, 1]` by more than 1e-3 (a logit model declared as a
//!   probability one) or a value that is not finite is an error, never a mask.
//! - Which output, and the scaling, are chosen in this order: the field of [`OnnxSpec`] when it is
//!   `Some`; else the model's `metadata_props` (`onnx.helper.set_model_props`):
//!   `marus.output = probability | logit`, `marus.input_scale`, `marus.input_offset` (decimal
//!   numbers); else the defaults above (`probability`). So a trained model can carry its own
//!   contract in the file and a caller can still override it. An unknown `marus.output` or a
//!   scale that is not a finite number is refused at load time.
//!
//! ## From the probability map to the lumen
//! ```text
//!   frame (w x h grey) --bilinear--> W x H --scale, offset--> model --[sigmoid if logit]-->
//!   probability (W x H) --bilinear--> w x h --p >= threshold (0.5)--> lit pixels
//!   --largest 4-connected component--> mask (255 / 0), area, centroid, confidence
//! ```
//! Bilinear resizing uses pixel centres (half-pixel, as ONNX `Resize` and OpenCV's `INTER_LINEAR`)
//! and no anti-aliasing filter; the probability, not the logit, is resized, so the map stays in
//! `[0, 1]`. Only the largest 4-connected lit component is kept
//! ([`OnnxSpec::keep_largest_component`], default on): the vessel is one cross-section, and a
//! learned model's stray specks elsewhere (speckle, a shadow) would pull the centroid away from it;
//! ties go to the component met first in row-major order. The confidence is the mean probability
//! inside the mask (0 when the mask is empty), the centroid the mean (column, row) of the mask's
//! pixels, the same pixel convention as [`super::LumenSegmenter`].
//!
//! Unlike the classical segmenter this one keeps no memory of previous frames (each frame stands
//! alone), so [`OnnxSegmenter::reset`] has nothing to forget.
//!
//! tract is third-party code running a user's file: its errors are turned into [`SegmentError`]s
//! naming the problem, and a panic inside it is caught and reported the same way, so a bad model
//! cannot bring the sweep down.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

use marus_engine::GrayImage;
use serde::{Deserialize, Serialize};
use tract_onnx::pb::{self, tensor_shape_proto::dimension, type_proto};
use tract_onnx::prelude::*;

use super::{LumenSegmentation, SegmentError, regions};

/// What the model's output means.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OutputKind {
    /// Per-pixel lumen probability in `[0, 1]` (the network ends in a Sigmoid).
    Probability,
    /// Per-pixel logit; the probability is `1 / (1 + exp(-logit))`.
    Logit,
}

/// How to read a model and turn its output into a mask (see the module documentation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OnnxSpec {
    /// What the output means; `None`: the model's `marus.output`, else [`OutputKind::Probability`].
    pub output: Option<OutputKind>,
    /// Factor from grey level to model input; `None`: the model's `marus.input_scale`, else 1/255.
    pub input_scale: Option<f32>,
    /// Added after the scaling; `None`: the model's `marus.input_offset`, else 0.
    pub input_offset: Option<f32>,
    /// Probability at or above which a pixel is lumen (default 0.5, in (0, 1)).
    pub threshold: f32,
    /// Keep only the largest 4-connected lit component (default true).
    pub keep_largest_component: bool,
}

impl Default for OnnxSpec {
    fn default() -> Self {
        Self {
            output: None,
            input_scale: None,
            input_offset: None,
            threshold: 0.5,
            keep_largest_component: true,
        }
    }
}

/// The metadata keys a model may carry its contract in.
pub mod metadata_keys {
    /// `probability` or `logit`.
    pub const OUTPUT: &str = "marus.output";
    /// A decimal number, the factor from grey level to input.
    pub const INPUT_SCALE: &str = "marus.input_scale";
    /// A decimal number, added after the scaling.
    pub const INPUT_OFFSET: &str = "marus.input_offset";
}

type Plan = TypedSimplePlan<TypedModel>;

/// The rows and columns a dynamic axis is checked at when the model is loaded: a multiple of 2^8,
/// so a U-Net of up to eight poolings accepts it.
const PROBE_SIZE: usize = 256;

/// A runnable model for one input size.
struct SizedPlan {
    /// (columns, rows) of the input.
    size: [usize; 2],
    plan: Plan,
}

/// Segments the lumen with a learned model (see the module documentation).
pub struct OnnxSegmenter {
    path: PathBuf,
    /// The parsed model, kept to build a plan for each new frame size when an axis is dynamic.
    model: InferenceModel,
    /// The model's (columns, rows) where fixed.
    model_size: [Option<usize>; 2],
    output: OutputKind,
    input_scale: f32,
    input_offset: f32,
    threshold: f32,
    keep_largest_component: bool,
    /// The plan of the last input size: frames of a stream share one size, so one is enough.
    plan: Option<SizedPlan>,
    // Scratch buffers of the connected components.
    visited: Vec<bool>,
    stack: Vec<usize>,
}

impl std::fmt::Debug for OnnxSegmenter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxSegmenter")
            .field("path", &self.path)
            .field("model_size", &self.model_size)
            .field("output", &self.output)
            .field("input_scale", &self.input_scale)
            .field("input_offset", &self.input_offset)
            .field("threshold", &self.threshold)
            .field("keep_largest_component", &self.keep_largest_component)
            .finish_non_exhaustive()
    }
}

impl OnnxSegmenter {
    /// Loads the model at `path` and checks it against the contract of the module documentation.
    pub fn load(path: &Path, spec: &OnnxSpec) -> Result<Self, SegmentError> {
        if !(spec.threshold > 0.0 && spec.threshold < 1.0) {
            return Err(SegmentError::InvalidParameter {
                field: "threshold",
                problem: format!("must lie in (0, 1), got {}", spec.threshold),
            });
        }
        let shown = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| SegmentError::ModelRead {
            path: shown.clone(),
            problem: e.to_string(),
        })?;
        let parse_error = |problem: String| SegmentError::ModelParse {
            path: shown.clone(),
            problem,
        };
        let contract_error = |problem: String| SegmentError::ModelContract {
            path: shown.clone(),
            problem,
        };
        let proto = guarded(|| tract_onnx::onnx().proto_model_for_read(&mut bytes.as_slice()))
            .map_err(|e| parse_error(format!("not an ONNX model: {e}")))?;
        let graph = proto
            .graph
            .as_ref()
            .ok_or_else(|| parse_error("not an ONNX model: the file holds no graph".into()))?;
        let model_size = input_size(graph).map_err(contract_error)?;
        check_declared_output(graph).map_err(contract_error)?;
        let metadata = |key: &str| {
            proto
                .metadata_props
                .iter()
                .find(|entry| entry.key == key)
                .map(|entry| entry.value.trim().to_owned())
        };
        let output = match (spec.output, metadata(metadata_keys::OUTPUT)) {
            (Some(kind), _) => kind,
            (None, None) => OutputKind::Probability,
            (None, Some(value)) => match value.as_str() {
                "probability" => OutputKind::Probability,
                "logit" => OutputKind::Logit,
                other => {
                    return Err(contract_error(format!(
                        "metadata `{}` = `{other}`: expected `probability` or `logit`",
                        metadata_keys::OUTPUT
                    )));
                }
            },
        };
        let number = |given: Option<f32>, field: &'static str, key: &str, default: f32| {
            let Some(value) = given else {
                let Some(text) = metadata(key) else {
                    return Ok(default);
                };
                return match text.parse::<f32>() {
                    Ok(value) if value.is_finite() => Ok(value),
                    _ => Err(contract_error(format!(
                        "metadata `{key}` = `{text}` is not a finite number"
                    ))),
                };
            };
            if value.is_finite() {
                Ok(value)
            } else {
                Err(SegmentError::InvalidParameter {
                    field,
                    problem: format!("must be finite, got {value}"),
                })
            }
        };
        let input_scale = number(
            spec.input_scale,
            "input_scale",
            metadata_keys::INPUT_SCALE,
            1.0 / 255.0,
        )?;
        let input_offset = number(
            spec.input_offset,
            "input_offset",
            metadata_keys::INPUT_OFFSET,
            0.0,
        )?;

        let model = guarded(|| tract_onnx::onnx().model_for_proto_model(&proto))
            .map_err(|e| parse_error(format!("tract cannot read the graph: {e}")))?;
        let mut segmenter = Self {
            path: path.to_owned(),
            model,
            model_size,
            output,
            input_scale,
            input_offset,
            threshold: spec.threshold,
            keep_largest_component: spec.keep_largest_component,
            plan: None,
            visited: Vec::new(),
            stack: Vec::new(),
        };
        segmenter.check_typed_output()?;
        if let [Some(columns), Some(rows)] = model_size {
            // A fixed size is planned now, so that an operator tract cannot run fails the load.
            segmenter.plan_for([columns, rows])?;
        }
        Ok(segmenter)
    }

    /// The model's file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The model's input (columns, rows) where fixed, `None` for an axis that takes the frame's.
    pub fn model_size(&self) -> [Option<usize>; 2] {
        self.model_size
    }

    /// What the output is read as, after the spec and the model's metadata.
    pub fn output_kind(&self) -> OutputKind {
        self.output
    }

    /// The input scaling `(scale, offset)`, after the spec and the model's metadata.
    pub fn input_scaling(&self) -> (f32, f32) {
        (self.input_scale, self.input_offset)
    }

    /// Nothing to forget: each frame is segmented on its own (kept so that both segmenters share
    /// one interface, [`super::FrameSegmenter`]).
    pub fn reset(&mut self) {}

    /// The lumen in `image`.
    pub fn segment(&mut self, image: &GrayImage) -> Result<LumenSegmentation, SegmentError> {
        let probability = self.probability(image)?;
        let (width, height) = (image.width() as usize, image.height() as usize);
        let lit: Vec<bool> = probability.iter().map(|p| *p >= self.threshold).collect();
        let pixels: Vec<usize> = if self.keep_largest_component {
            let all = vec![true; lit.len()];
            regions::components(&lit, &all, width, height, &mut self.visited, &mut self.stack)
                .into_iter()
                .fold(None::<regions::Region>, |best, region| match best {
                    Some(b) if b.pixels.len() >= region.pixels.len() => Some(b),
                    _ => Some(region),
                })
                .map(|region| region.pixels)
                .unwrap_or_default()
        } else {
            (0..lit.len()).filter(|i| lit[*i]).collect()
        };
        let mut mask = vec![0u8; width * height];
        let (mut sum_p, mut sum_c, mut sum_r) = (0.0f64, 0.0f64, 0.0f64);
        for &i in &pixels {
            mask[i] = 255;
            sum_p += f64::from(probability[i]);
            sum_c += (i % width) as f64;
            sum_r += (i / width) as f64;
        }
        let area_px = pixels.len();
        let n = area_px as f64;
        let mask = GrayImage::new(image.width(), image.height(), mask)
            .expect("the mask has the pixels of a frame that already has that non-empty size");
        Ok(LumenSegmentation {
            mask,
            confidence: if area_px == 0 {
                0.0
            } else {
                (sum_p / n).clamp(0.0, 1.0)
            },
            centroid_px: (area_px > 0).then(|| [sum_c / n, sum_r / n]),
            area_px,
        })
    }

    /// The per-pixel lumen probability of `image`, row-major, the frame's size, in `[0, 1]`.
    pub fn probability(&mut self, image: &GrayImage) -> Result<Vec<f32>, SegmentError> {
        let frame = [image.width() as usize, image.height() as usize];
        let size = [
            self.model_size[0].unwrap_or(frame[0]),
            self.model_size[1].unwrap_or(frame[1]),
        ];
        let grey: Vec<f32> = image.pixels().iter().map(|v| f32::from(*v)).collect();
        let mut input = resize_bilinear(&grey, frame, size);
        for x in &mut input {
            *x = *x * self.input_scale + self.input_offset;
        }
        let tensor = Tensor::from_shape(&[1, 1, size[1], size[0]], &input)
            .map_err(|e| SegmentError::Inference(format!("building the input tensor: {e}")))?;
        let plan = self.plan_for(size)?;
        let outputs = guarded(|| plan.run(tvec!(tensor.into())))
            .map_err(|e| SegmentError::Inference(format!("running the model: {e}")))?;
        let output = outputs
            .first()
            .ok_or_else(|| SegmentError::ModelOutput("the model returned no output".into()))?;
        let expected = [1, 1, size[1], size[0]];
        if output.shape() != expected {
            return Err(SegmentError::ModelOutput(format!(
                "expected an output of shape {expected:?} (the input's), got {:?}",
                output.shape()
            )));
        }
        let values = output.as_slice::<f32>().map_err(|_| {
            SegmentError::ModelOutput(format!("expected f32 output, got {:?}", output.datum_type()))
        })?;
        let mut probability = Vec::with_capacity(values.len());
        for (i, &v) in values.iter().enumerate() {
            if !v.is_finite() {
                return Err(SegmentError::ModelOutput(format!(
                    "output value {v} at (column {}, row {})",
                    i % size[0],
                    i / size[0]
                )));
            }
            probability.push(match self.output {
                OutputKind::Logit => 1.0 / (1.0 + (-v).exp()),
                OutputKind::Probability => {
                    if !(-1e-3..=1.0 + 1e-3).contains(&v) {
                        return Err(SegmentError::ModelOutput(format!(
                            "probability {v} outside [0, 1] at (column {}, row {}): is the output a \
                             logit? (set `{}` = `logit` or OnnxSpec::output)",
                            i % size[0],
                            i / size[0],
                            metadata_keys::OUTPUT
                        )));
                    }
                    v.clamp(0.0, 1.0)
                }
            });
        }
        Ok(resize_bilinear(&probability, size, frame))
    }

    /// The plan for inputs of `size` (columns, rows), built when the size changes.
    fn plan_for(&mut self, size: [usize; 2]) -> Result<&Plan, SegmentError> {
        if self.plan.as_ref().is_none_or(|p| p.size != size) {
            let model = self.model.clone();
            let fact = InferenceFact::dt_shape(f32::datum_type(), tvec![1, 1, size[1], size[0]]);
            let plan = guarded(|| model.with_input_fact(0, fact)?.into_optimized()?.into_runnable())
                .map_err(|e| SegmentError::ModelParse {
                    path: self.path.display().to_string(),
                    problem: format!(
                        "tract cannot run the model on a {} x {} input: {e}",
                        size[0], size[1]
                    ),
                })?;
            self.plan = Some(SizedPlan { size, plan });
        }
        Ok(&self
            .plan
            .as_ref()
            .expect("the plan was just built for this size")
            .plan)
    }

    /// The output shape as tract infers it: rank 4, one batch, one channel, the input's size. A
    /// dynamic axis is checked at [`PROBE_SIZE`]: tract cannot type a U-Net with symbolic sizes (its
    /// pooling and up-sampling give `2*(H/2)`, which tract cannot prove equal to `H` for the skip
    /// connection), and a concrete size also catches an operator tract cannot translate.
    fn check_typed_output(&self) -> Result<(), SegmentError> {
        let contract_error = |problem: String| SegmentError::ModelContract {
            path: self.path.display().to_string(),
            problem,
        };
        let size = [
            self.model_size[0].unwrap_or(PROBE_SIZE),
            self.model_size[1].unwrap_or(PROBE_SIZE),
        ];
        let model = self.model.clone();
        let fact = InferenceFact::dt_shape(f32::datum_type(), tvec![1, 1, size[1], size[0]]);
        let typed = guarded(move || model.with_input_fact(0, fact)?.into_typed()).map_err(|e| {
            SegmentError::ModelParse {
                path: self.path.display().to_string(),
                problem: format!(
                    "tract cannot infer the model's shapes for a {} x {} input: {e}",
                    size[0], size[1]
                ),
            }
        })?;
        if typed.outputs.len() != 1 {
            return Err(contract_error(format!(
                "expected one output, the model has {}",
                typed.outputs.len()
            )));
        }
        let fact = typed
            .output_fact(0)
            .map_err(|e| contract_error(format!("the output: {e}")))?;
        if fact.datum_type != f32::datum_type() {
            return Err(contract_error(format!(
                "expected an f32 output, got {:?}",
                fact.datum_type
            )));
        }
        let dims = fact.shape.dims();
        let concrete = |d: &TDim| d.to_i64().ok();
        let mismatch = || {
            contract_error(format!(
                "expected an output of shape [1, 1, H, W], the input's rows and columns, got [{}]",
                dims.iter()
                    .map(ToString::to_string)
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        };
        if dims.len() != 4 {
            return Err(mismatch());
        }
        for (axis, expected) in [(0, 1), (1, 1), (2, size[1]), (3, size[0])] {
            if concrete(&dims[axis]).and_then(|n| usize::try_from(n).ok()) != Some(expected) {
                return Err(mismatch());
            }
        }
        Ok(())
    }
}

/// Runs third-party code on a user's file: its error, or a panic inside it, as a message.
fn guarded<T>(f: impl FnOnce() -> TractResult<T>) -> Result<T, String> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(value)) => Ok(value),
        // `{:#}` prints anyhow's chain of causes on one line.
        Ok(Err(e)) => Err(format!("{e:#}")),
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| (*s).to_owned())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "no message".into());
            Err(format!("tract panicked: {what}"))
        }
    }
}

/// The element type, rank and channels of the graph's one input; its (columns, rows) where fixed.
fn input_size(graph: &pb::GraphProto) -> Result<[Option<usize>; 2], String> {
    // Before IR version 4 the initializers were listed among the inputs too.
    let inputs: Vec<&pb::ValueInfoProto> = graph
        .input
        .iter()
        .filter(|input| !graph.initializer.iter().any(|init| init.name == input.name))
        .collect();
    let [input] = inputs.as_slice() else {
        return Err(format!(
            "expected one input [1, 1, H, W], the model has {}",
            inputs.len()
        ));
    };
    let dims = tensor_dims(input, "input")?;
    let shown = show_dims(&dims);
    if dims.len() != 4 {
        return Err(format!(
            "input `{}`: expected rank 4 [1, 1, H, W], got {shown}",
            input.name
        ));
    }
    if let Some(batch) = dims[0]
        && batch != 1
    {
        return Err(format!(
            "input `{}`: expected a batch of 1, got {shown}",
            input.name
        ));
    }
    match dims[1] {
        Some(1) => {}
        Some(channels) => {
            return Err(format!(
                "input `{}`: expected 1 channel (grey B-mode), got {channels} in {shown}",
                input.name
            ));
        }
        None => {
            return Err(format!(
                "input `{}`: the channel count must be fixed at 1, got {shown}",
                input.name
            ));
        }
    }
    let fixed = |d: Option<i64>| {
        d.map(|n| usize::try_from(n).map_err(|_| format!("input `{}`: size {n} in {shown}", input.name)))
            .transpose()
    };
    Ok([fixed(dims[3])?, fixed(dims[2])?])
}

/// The declared shape of the graph's output, where the file declares one: rank 4 and one channel.
fn check_declared_output(graph: &pb::GraphProto) -> Result<(), String> {
    let [output] = graph.output.as_slice() else {
        return Err(format!(
            "expected one output [1, 1, H, W], the model has {}",
            graph.output.len()
        ));
    };
    let has_shape = matches!(
        &output.r#type.as_ref().and_then(|t| t.value.as_ref()),
        Some(type_proto::Value::TensorType(t)) if t.shape.is_some()
    );
    if !has_shape {
        return Ok(());
    }
    let dims = tensor_dims(output, "output")?;
    if dims.len() != 4 || dims[0].is_some_and(|b| b != 1) || dims[1].is_some_and(|c| c != 1) {
        return Err(format!(
            "output `{}`: expected [1, 1, H, W] (one lumen probability or logit per pixel), got {}",
            output.name,
            show_dims(&dims)
        ));
    }
    Ok(())
}

/// The dimensions of an f32 tensor value, `None` for one without a fixed value.
fn tensor_dims(value: &pb::ValueInfoProto, role: &str) -> Result<Vec<Option<i64>>, String> {
    let Some(type_proto::Value::TensorType(tensor)) = value.r#type.as_ref().and_then(|t| t.value.as_ref())
    else {
        return Err(format!("{role} `{}` is not a tensor", value.name));
    };
    if tensor.elem_type != pb::tensor_proto::DataType::Float as i32 {
        let name = pb::tensor_proto::DataType::from_i32(tensor.elem_type)
            .map_or_else(|| format!("type {}", tensor.elem_type), |t| format!("{t:?}"));
        return Err(format!(
            "{role} `{}`: expected f32 (FLOAT), got {name}",
            value.name
        ));
    }
    let Some(shape) = &tensor.shape else {
        return Err(format!("{role} `{}` declares no shape", value.name));
    };
    Ok(shape
        .dim
        .iter()
        .map(|d| match d.value {
            Some(dimension::Value::DimValue(n)) => Some(n),
            _ => None,
        })
        .collect())
}

fn show_dims(dims: &[Option<i64>]) -> String {
    let shown: Vec<String> = dims
        .iter()
        .map(|d| d.map_or_else(|| "?".to_owned(), |n| n.to_string()))
        .collect();
    format!("[{}]", shown.join(", "))
}

/// Bilinear resampling of a row-major `from` (columns, rows) image to `to`, pixel centres aligned
/// (half-pixel), edges clamped; a copy when the sizes agree.
fn resize_bilinear(values: &[f32], from: [usize; 2], to: [usize; 2]) -> Vec<f32> {
    if from == to {
        return values.to_vec();
    }
    // Per output column (row): the two source columns (rows) and the weight of the second.
    let taps = |n_from: usize, n_to: usize| -> Vec<(usize, usize, f32)> {
        let ratio = n_from as f64 / n_to as f64;
        (0..n_to)
            .map(|x| {
                let s = ((x as f64 + 0.5) * ratio - 0.5).clamp(0.0, (n_from - 1) as f64);
                let s0 = s.floor() as usize;
                let s1 = (s0 + 1).min(n_from - 1);
                (s0, s1, (s - s0 as f64) as f32)
            })
            .collect()
    };
    let columns = taps(from[0], to[0]);
    let rows = taps(from[1], to[1]);
    let mut out = Vec::with_capacity(to[0] * to[1]);
    for &(r0, r1, wr) in &rows {
        let (top, bottom) = (&values[r0 * from[0]..], &values[r1 * from[0]..]);
        for &(c0, c1, wc) in &columns {
            let upper = top[c0] + (top[c1] - top[c0]) * wc;
            let lower = bottom[c0] + (bottom[c1] - bottom[c0]) * wc;
            out.push(upper + (lower - upper) * wr);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resizing_keeps_constants_and_linear_ramps_and_is_a_copy_at_the_same_size() {
        let ramp: Vec<f32> = (0..6 * 4)
            .map(|i| (i % 6) as f32 * 2.0 + (i / 6) as f32)
            .collect();
        assert_eq!(resize_bilinear(&ramp, [6, 4], [6, 4]), ramp);
        let constant = resize_bilinear(&[0.25; 12], [4, 3], [9, 7]);
        assert!(constant.iter().all(|v| (v - 0.25).abs() < 1e-7));
        // Doubling: output pixel centre x maps to (x + 0.5) / 2 - 0.5 in the source; inside the
        // clamped border a linear ramp stays the same ramp.
        let up = resize_bilinear(&ramp, [6, 4], [12, 8]);
        for row in 1..7 {
            for column in 1..11 {
                let (sx, sy) = (column as f32 / 2.0 - 0.25, row as f32 / 2.0 - 0.25);
                let v = up[row * 12 + column];
                assert!((v - (sx * 2.0 + sy)).abs() < 1e-5, "({column}, {row}): {v}");
            }
        }
        // Halving a pixel-doubled image gives it back: each output centre falls midway between two
        // equal source pixels.
        let doubled: Vec<f32> = (0..12 * 8)
            .map(|i| ramp[(i / 12 / 2) * 6 + (i % 12) / 2])
            .collect();
        let halved = resize_bilinear(&doubled, [12, 8], [6, 4]);
        assert!(
            halved.iter().zip(&ramp).all(|(a, b)| (a - b).abs() < 1e-6),
            "{halved:?}"
        );
    }

    #[test]
    fn a_missing_file_and_a_bad_threshold_are_named() {
        let missing = Path::new("/nonexistent/marus/model.onnx");
        match OnnxSegmenter::load(missing, &OnnxSpec::default()) {
            Err(SegmentError::ModelRead { path, .. }) => assert!(path.contains("model.onnx")),
            other => panic!("{other:?}"),
        }
        let spec = OnnxSpec {
            threshold: 1.0,
            ..OnnxSpec::default()
        };
        match OnnxSegmenter::load(missing, &spec) {
            Err(SegmentError::InvalidParameter { field, .. }) => assert_eq!(field, "threshold"),
            other => panic!("{other:?}"),
        }
    }
}
