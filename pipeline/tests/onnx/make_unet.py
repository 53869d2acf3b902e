#!/usr/bin/env python3
"""Builds the ONNX models that `pipeline/tests/onnx_segmenter.rs` runs through `OnnxSegmenter`,
and the reference outputs it compares them with.

The models are written with `onnx.helper` (no torch), weights drawn from a fixed seed, so a rerun
gives the same bytes. The reference is an independent numpy implementation of the same network
(float64), cross-checked here with `onnx.reference.ReferenceEvaluator` so that a disagreement in the
Rust test points at tract or the segmenter, not at this script.

    python3 make_unet.py OUT_DIR

writes into OUT_DIR:
  unet.onnx               the small U-Net, input fixed at [1, 1, 40, 56], `marus.output = probability`
  unet_dynamic.onnx       the same network and weights with input [1, 1, H, W]
  unet_input_K.u8         grey input K (raw bytes, 56 columns x 40 rows, row-major), K = 0, 1, 2
  unet_reference_K.f32    its reference probability map (raw little-endian f32, same layout)
  dark_probability.onnx   the hand-designed dark-region detector, input [1, 1, H, W], Sigmoid output
  dark_logit.onnx         the same without the Sigmoid, `marus.output = logit`
  rgb_input.onnx          a model whose input has 3 channels (the segmenter must refuse it)
  two_channel_output.onnx a model whose output has 2 channels (the segmenter must refuse it)
  bad_metadata.onnx       the dark-region detector with `marus.output = banana` (refused too)
"""

import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 13
# IR version 8 (ONNX 1.10): old enough for every runtime that reads opset 13, tract included.
IR_VERSION = 8
HEIGHT, WIDTH = 40, 56


# ----------------------------------------------------------------------------------------------
# The numpy network: NCHW, float64, written from the ONNX operator definitions.


def conv2d(x, w, b, pad):
    """ONNX Conv, stride 1, symmetric zero padding `pad`."""
    n, c, h, wd = x.shape
    o, ci, kh, kw = w.shape
    assert ci == c
    xp = np.pad(x, ((0, 0), (0, 0), (pad, pad), (pad, pad)))
    oh, ow = h + 2 * pad - kh + 1, wd + 2 * pad - kw + 1
    out = np.zeros((n, o, oh, ow))
    for dy in range(kh):
        for dx in range(kw):
            patch = xp[:, :, dy : dy + oh, dx : dx + ow]
            out += np.einsum("nchw,oc->nohw", patch, w[:, :, dy, dx])
    return out + b[None, :, None, None]


def relu(x):
    return np.maximum(x, 0.0)


def max_pool_2x2(x):
    n, c, h, w = x.shape
    return x[:, :, : h // 2 * 2, : w // 2 * 2].reshape(n, c, h // 2, 2, w // 2, 2).max(axis=(3, 5))


def conv_transpose_2x2_stride2(x, w, b):
    """ONNX ConvTranspose, kernel 2, stride 2, no padding: the U-Net's up-convolution."""
    n, c, h, wd = x.shape
    ci, o, kh, kw = w.shape
    assert ci == c and (kh, kw) == (2, 2)
    out = np.zeros((n, o, 2 * h, 2 * wd))
    for a in range(2):
        for bb in range(2):
            out[:, :, a::2, bb::2] = np.einsum("nchw,co->nohw", x, w[:, :, a, bb])
    return out + b[None, :, None, None]


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def unet_weights(seed=20240611):
    """He-initialised weights; the last bias puts the output near 0.5 so that masks are not empty."""
    rng = np.random.default_rng(seed)

    def conv(o, c, k):
        w = rng.normal(0.0, np.sqrt(2.0 / (c * k * k)), size=(o, c, k, k))
        b = rng.normal(0.0, 0.1, size=(o,))
        return w, b

    weights = {
        "enc1": conv(4, 1, 3),
        "enc2": conv(4, 4, 3),
        "mid1": conv(8, 4, 3),
        "mid2": conv(8, 8, 3),
        "dec1": conv(4, 8, 3),
        "head": conv(1, 4, 1),
    }
    up_w = rng.normal(0.0, np.sqrt(2.0 / (8 * 4)), size=(8, 4, 2, 2))
    up_b = rng.normal(0.0, 0.1, size=(4,))
    weights["up"] = (up_w, up_b)
    head_w, _ = weights["head"]
    weights["head"] = (head_w, np.array([-0.3]))
    # Rounded to float32 once, so the numpy reference and the ONNX file hold the same numbers.
    return {k: (w.astype(np.float32), b.astype(np.float32)) for k, (w, b) in weights.items()}


def unet_numpy(x, weights):
    """The network of `unet_graph`, in float64."""
    w = {k: (a.astype(np.float64), b.astype(np.float64)) for k, (a, b) in weights.items()}
    e = relu(conv2d(x, *w["enc1"], pad=1))
    e = relu(conv2d(e, *w["enc2"], pad=1))
    m = max_pool_2x2(e)
    m = relu(conv2d(m, *w["mid1"], pad=1))
    m = relu(conv2d(m, *w["mid2"], pad=1))
    u = conv_transpose_2x2_stride2(m, *w["up"])
    d = np.concatenate([e, u], axis=1)
    d = relu(conv2d(d, *w["dec1"], pad=1))
    return sigmoid(conv2d(d, *w["head"], pad=0))


# ----------------------------------------------------------------------------------------------
# The ONNX graphs.


def initializers(weights):
    inits = []
    for name, (w, b) in weights.items():
        inits.append(numpy_helper.from_array(w, f"{name}_w"))
        inits.append(numpy_helper.from_array(b, f"{name}_b"))
    return inits


def conv_node(x, name, out, k):
    pad = k // 2
    return helper.make_node(
        "Conv", [x, f"{name}_w", f"{name}_b"], [out], kernel_shape=[k, k], pads=[pad] * 4
    )


def model(graph, props):
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="marus-tests")
    m.ir_version = IR_VERSION
    if props:
        helper.set_model_props(m, props)
    onnx.checker.check_model(m)
    return m


def unet_graph(weights, height, width):
    nodes = [
        conv_node("input", "enc1", "e1", 3),
        helper.make_node("Relu", ["e1"], ["e1r"]),
        conv_node("e1r", "enc2", "e2", 3),
        helper.make_node("Relu", ["e2"], ["skip"]),
        helper.make_node("MaxPool", ["skip"], ["pooled"], kernel_shape=[2, 2], strides=[2, 2]),
        conv_node("pooled", "mid1", "m1", 3),
        helper.make_node("Relu", ["m1"], ["m1r"]),
        conv_node("m1r", "mid2", "m2", 3),
        helper.make_node("Relu", ["m2"], ["m2r"]),
        helper.make_node(
            "ConvTranspose", ["m2r", "up_w", "up_b"], ["up"], kernel_shape=[2, 2], strides=[2, 2]
        ),
        helper.make_node("Concat", ["skip", "up"], ["cat"], axis=1),
        conv_node("cat", "dec1", "d1", 3),
        helper.make_node("Relu", ["d1"], ["d1r"]),
        conv_node("d1r", "head", "logit", 1),
        helper.make_node("Sigmoid", ["logit"], ["probability"]),
    ]
    shape = [1, 1, height, width]
    return helper.make_graph(
        nodes,
        "unet",
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, shape)],
        [helper.make_tensor_value_info("probability", TensorProto.FLOAT, shape)],
        initializers(weights),
    )


# The dark-region detector: a 7 x 7 box blur (1.75 mm at the twin's 0.25 mm pixels: about ten
# speckle grains across, and narrow next to the smallest 2 mm lumen radius of the test, whose edge
# a wider box rounds off), then logit = slope * (level - blur): a smoothed pixel darker than
# `DARK_LEVEL` (of 1 = white) is lumen. The twin's tissue shows about 0.45 and its lumen about 0;
# the level sits a little below half the tissue because the bright wall ring lifts the blur at the
# lumen's edge. Chosen on the test's frames (0.2 shrinks the small lumen, 0.35 lets the deep,
# attenuated tissue in).
DARK_BOX = 7
DARK_LEVEL = 0.25
DARK_SLOPE = 40.0


def dark_graph(with_sigmoid):
    k = DARK_BOX
    w = np.full((1, 1, k, k), -DARK_SLOPE / (k * k), dtype=np.float32)
    b = np.array([DARK_SLOPE * DARK_LEVEL], dtype=np.float32)
    # Edge padding, not the Conv's zeros: a zero border would darken a band along the frame's edges
    # that the detector would take for lumen.
    pads = numpy_helper.from_array(np.array([0, 0, k // 2, k // 2, 0, 0, k // 2, k // 2], dtype=np.int64), "pads")
    nodes = [
        helper.make_node("Pad", ["input", "pads"], ["padded"], mode="edge"),
        helper.make_node("Conv", ["padded", "blur_w", "blur_b"], ["logit"], kernel_shape=[k, k]),
    ]
    output = "logit"
    if with_sigmoid:
        nodes.append(helper.make_node("Sigmoid", ["logit"], ["probability"]))
        output = "probability"
    shape = [1, 1, "H", "W"]
    return helper.make_graph(
        nodes,
        "dark_region_detector",
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, shape)],
        [helper.make_tensor_value_info(output, TensorProto.FLOAT, shape)],
        initializers({"blur": (w, b)}) + [pads],
    )


def single_conv_graph(in_channels, out_channels):
    rng = np.random.default_rng(7)
    w = rng.normal(size=(out_channels, in_channels, 3, 3)).astype(np.float32)
    b = np.zeros(out_channels, dtype=np.float32)
    return helper.make_graph(
        [conv_node("input", "c", "output", 3)],
        "wrong_shape",
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, in_channels, 32, 32])],
        [helper.make_tensor_value_info("output", TensorProto.FLOAT, [1, out_channels, 32, 32])],
        initializers({"c": (w, b)}),
    )


def unet_inputs():
    """Three grey frames (uint8, rows x columns): noise, a dark disc in bright speckle, a ramp."""
    rng = np.random.default_rng(3)
    noise = rng.integers(0, 256, size=(HEIGHT, WIDTH), dtype=np.uint8)
    rows, cols = np.mgrid[0:HEIGHT, 0:WIDTH]
    disc = np.where((rows - 18.5) ** 2 + (cols - 30.0) ** 2 < 9.0**2, 10, 160) + rng.integers(
        0, 60, size=(HEIGHT, WIDTH)
    )
    ramp = (cols * 255 // (WIDTH - 1) + rows) % 256
    return [noise, disc.astype(np.uint8), ramp.astype(np.uint8)]


def main():
    if len(sys.argv) != 2:
        sys.exit("usage: make_unet.py OUT_DIR")
    out = sys.argv[1]
    os.makedirs(out, exist_ok=True)

    weights = unet_weights()
    unet = model(unet_graph(weights, HEIGHT, WIDTH), {"marus.output": "probability"})
    onnx.save(unet, os.path.join(out, "unet.onnx"))
    onnx.save(model(unet_graph(weights, "H", "W"), {}), os.path.join(out, "unet_dynamic.onnx"))

    try:
        from onnx.reference import ReferenceEvaluator
    except ImportError:  # onnx older than 1.13: the numpy network stands alone
        ReferenceEvaluator = None
    evaluator = ReferenceEvaluator(unet) if ReferenceEvaluator else None
    worst_cross = 0.0
    for k, grey in enumerate(unet_inputs()):
        x = (grey.astype(np.float64) / 255.0)[None, None]
        reference = unet_numpy(x, weights)[0, 0].astype("<f4")
        if evaluator is not None:
            (theirs,) = evaluator.run(None, {"input": x.astype(np.float32)})
            worst_cross = max(worst_cross, float(np.abs(theirs[0, 0] - reference).max()))
        grey.astype(np.uint8).tofile(os.path.join(out, f"unet_input_{k}.u8"))
        reference.tofile(os.path.join(out, f"unet_reference_{k}.f32"))
    if worst_cross > 1e-5:
        sys.exit(f"the numpy U-Net and onnx's ReferenceEvaluator differ by {worst_cross:.3g}")
    print(f"numpy vs onnx ReferenceEvaluator: max abs difference {worst_cross:.3g}")

    onnx.save(model(dark_graph(True), {"marus.output": "probability"}), os.path.join(out, "dark_probability.onnx"))
    onnx.save(model(dark_graph(False), {"marus.output": "logit"}), os.path.join(out, "dark_logit.onnx"))
    onnx.save(model(single_conv_graph(3, 1), {}), os.path.join(out, "rgb_input.onnx"))
    onnx.save(model(single_conv_graph(1, 2), {}), os.path.join(out, "two_channel_output.onnx"))
    onnx.save(model(dark_graph(True), {"marus.output": "banana"}), os.path.join(out, "bad_metadata.onnx"))


if __name__ == "__main__":
    main()
