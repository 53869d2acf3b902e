"""Compounding from Python: byte-identical to the `marus compound` CLI, PLUS's regression volumes,
streaming equals one-shot, segment corrections, the GIL released."""

import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import marus
from conftest import run_cli

PLUS_CASES = [
    # (config, PLUS reference volume)
    ("PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml", "VolumeReconstructorTestNNMEANvolumeRef.mha"),
    ("PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_LN_MAXI.xml", "VolumeReconstructorTestLNMAXIvolumeRef.mha"),
    ("PlusDeviceSet_VolumeReconstructionOnly_SonixRP_TRUS_D70mm_NN_LATE.xml", "VolumeReconstructorTestNNLATEvolumeRef.mha"),
]


@pytest.mark.parametrize(
    "method, compounding, fill_holes, backend",
    [
        ("pnn", "mean", False, "cpu"),
        ("linear", "max", True, "cpu"),
        ("vnn", "mean", False, "cpu"),
        ("pnn", "latest", True, "auto"),
    ],
)
def test_compound_equals_the_cli_byte_for_byte(
    sweep_arrays, marus_cli, tmp_path, method, compounding, fill_holes, backend
):
    frames, poses = sweep_arrays
    sequence = tmp_path / "sweep.igs.mha"
    marus.Sweep(frames, poses).write(sequence)
    cli_out = tmp_path / "cli.mha"
    args = [
        "compound", "--input", str(sequence), "--output", str(cli_out), "--spacing", "0.5",
        "--method", method, "--compounding", compounding, "--backend", backend,
    ]
    if fill_holes:
        args.append("--fill-holes")
    run_cli(marus_cli, *args)
    volume = marus.compound(
        frames, poses, spacing=0.5, method=method, compounding=compounding, fill_holes=fill_holes, backend=backend
    )
    py_out = tmp_path / "python.mha"
    volume.write(py_out)
    assert py_out.read_bytes() == cli_out.read_bytes()
    # Not a trivially empty volume: a good part of the box is covered.
    assert (volume.array > 0).mean() > 0.2


@pytest.mark.parametrize("config, reference", PLUS_CASES)
def test_compound_plus_reproduces_plus(plus_dir, config, reference):
    volume = marus.compound_plus(
        plus_dir / "SpinePhantomFreehand.igs.mha", plus_dir / "config" / config, backend="cpu"
    )
    expected = marus.read_volume(plus_dir / "reference" / reference)
    assert volume.dims == expected.dims
    np.testing.assert_allclose(volume.origin, expected.origin, atol=1e-3)
    np.testing.assert_allclose(volume.spacing, expected.spacing, atol=1e-9)
    difference = np.abs(volume.array.astype(np.int16) - expected.array.astype(np.int16))
    within = (difference <= 2).mean()
    exact = (difference == 0).mean()
    print(f"{config}: {within:.5f} of {difference.size} voxels within 2 grey levels, {exact:.5f} exact")
    # IGSIO's regression tolerance is 2 grey levels per voxel (engine/tests/plus_conformance.rs accepts
    # 99% of the voxels within it); held to more here: 99.9% within 2 and 99% identical (measured: 100%
    # within 2 for all three configs; 99.45%, 100% and 100% identical).
    assert within >= 0.999 and exact >= 0.99
    comparison = marus.compare(volume, expected)
    assert comparison.within_tolerance_all == pytest.approx(within, abs=1e-12)


def test_compound_plus_equals_the_cli_with_config(plus_dir, marus_cli, tmp_path):
    config = plus_dir / "config" / PLUS_CASES[0][0]
    sequence = plus_dir / "SpinePhantomFreehand.igs.mha"
    cli_out = tmp_path / "cli.nrrd"
    run_cli(marus_cli, "compound", "--input", str(sequence), "--config", str(config), "--output", str(cli_out),
            "--method", "linear", "--spacing", "0.8", "--backend", "cpu")
    volume = marus.compound_plus(sequence, config, method="linear", spacing=0.8, backend="cpu")
    py_out = tmp_path / "python.nrrd"
    volume.write(py_out)
    assert py_out.read_bytes() == cli_out.read_bytes()


def box_of(volume: marus.Volume) -> dict:
    return {"origin": tuple(volume.origin), "dims": volume.dims}


def test_streaming_compounder_equals_one_shot(sweep_arrays):
    frames, poses = sweep_arrays
    one_shot = marus.compound(frames, poses, spacing=0.5, method="linear", fill_holes=True, backend="cpu")
    live = marus.Compounder(extent=one_shot, method="linear", fill_holes=True, backend="cpu")
    assert live.dims == one_shot.dims
    for i, (frame, pose) in enumerate(zip(frames, poses)):
        assert live.add_frame(frame, pose, timestamp=0.02 * i)
        if i == 17:
            partial = live.snapshot()  # a live view mid-sweep must not disturb the result
            assert 0 < (partial.array > 0).sum() < (one_shot.array > 0).sum()
    final = live.snapshot()
    np.testing.assert_array_equal(final.array, one_shot.array)
    np.testing.assert_array_equal(final.origin, one_shot.origin)
    assert live.stats["frames_accepted"] == len(frames)
    # The same box given as a dict.
    explicit = marus.compound(frames, poses, spacing=0.5, extent=box_of(one_shot), method="linear", fill_holes=True,
                              backend="cpu")
    np.testing.assert_array_equal(explicit.array, one_shot.array)


@pytest.mark.parametrize("accumulation", ["plus", "order-free"])
def test_segment_correction_after_the_fact_equals_correcting_up_front(sweep_arrays, accumulation):
    frames, poses = sweep_arrays
    n = len(frames)
    segments = (np.arange(n) >= n // 2).astype(np.uint32)
    correction = np.eye(4)
    correction[:3, :3] = np.array([[0.9998477, -0.0174524, 0.0], [0.0174524, 0.9998477, 0.0], [0.0, 0.0, 1.0]])
    correction[:3, 3] = [1.5, -0.75, 0.25]
    options = dict(segments=segments, accumulation=accumulation, backend="cpu")
    up_front = marus.compound(frames, poses, spacing=0.5, corrections={1: correction}, **options)
    uncorrected = marus.compound(frames, poses, extent=up_front, **options)
    live = marus.Compounder(extent=up_front, accumulation=accumulation, backend="cpu")
    for frame, pose, segment in zip(frames, poses, segments):
        live.add_frame(frame, pose, segment=int(segment))
    before = live.snapshot()
    np.testing.assert_array_equal(before.array, uncorrected.array)
    live.set_segment_correction(1, correction)
    after = live.snapshot()
    stats = live.stats
    assert stats["accumulation"] == accumulation
    if accumulation == "plus":
        # PLUS's running mean depends on the order: every kept frame is compounded again.
        assert (stats["replays"], stats["frames_resummed"]) == (1, 0)
    else:
        # Order-free: only segment 1's frames leave the sums with the old pose and come back.
        assert (stats["replays"], stats["frames_resummed"]) == (0, n - n // 2)
    np.testing.assert_array_equal(after.array, up_front.array)
    changed = (after.array != before.array).mean()
    assert changed > 0.05, f"the correction moved only {changed:.3f} of the voxels"


def test_gpu_and_cpu_backends_agree(sweep_arrays):
    """The WGSL kernels (wgpu: a GPU, or lavapipe on CI) and the CPU mirrors give the same voxels."""
    frames, poses = sweep_arrays
    cpu = marus.compound(frames, poses, spacing=0.5, method="linear", fill_holes=True, backend="cpu")
    try:
        gpu = marus.compound(frames, poses, spacing=0.5, method="linear", fill_holes=True, backend="gpu")
    except marus.CompoundError as error:
        if os.environ.get("MARUS_REQUIRE_GPU") == "1":
            raise
        pytest.skip(f"no wgpu adapter here: {error}")
    assert gpu.metadata["backend"].startswith("gpu:") and cpu.metadata["backend"].startswith("cpu:")
    np.testing.assert_array_equal(gpu.array, cpu.array)


def test_invalid_frames_are_skipped(sweep_arrays):
    frames, poses = sweep_arrays
    valid = np.ones(len(frames), dtype=bool)
    valid[::2] = False
    box = marus.compound(frames, poses, spacing=0.5, backend="cpu")
    odd = marus.compound(frames[1::2], poses[1::2], extent=box, backend="cpu")
    masked = marus.compound(frames, poses, extent=box, valid=valid, backend="cpu")
    np.testing.assert_array_equal(masked.array, odd.array)
    assert masked.metadata["frames_skipped"] == len(frames) // 2


def test_clip_and_fan_masks_remove_pixels(sweep_arrays):
    frames, poses = sweep_arrays
    full = marus.compound(frames, poses, spacing=0.5, backend="cpu")
    clipped = marus.compound(frames, poses, extent=full, clip=((0, 0), (31, 47)), backend="cpu")
    same = marus.compound(frames, poses, extent=full, clip={"origin": (0, 0), "size": (31, 47)}, backend="cpu")
    np.testing.assert_array_equal(clipped.array, same.array)
    assert 0.3 < (clipped.array > 0).sum() / (full.array > 0).sum() < 0.7
    fan = marus.compound(
        frames, poses, extent=full,
        fan={"FanAnglesDeg": (-30, 30), "origin_px": (32, 0), "radius_stop_px": 45}, backend="cpu",
    )
    assert (fan.array > 0).sum() < 0.8 * (full.array > 0).sum()


def test_fill_holes_kernel_list_fills_the_gaps(sweep_arrays):
    frames, poses = sweep_arrays
    sparse = marus.compound(frames[::3], poses[::3], spacing=0.3, backend="cpu")
    kernels = [
        {"type": "STICK", "stick_length_limit": 9, "number_of_sticks_to_use": 1},
        {"Type": "NEAREST_NEIGHBOR", "Size": 5, "MinimumKnownVoxelsRatio": 0.2},
    ]
    filled = marus.compound(frames[::3], poses[::3], extent=sparse, fill_holes=kernels, backend="cpu")
    assert (filled.array > 0).sum() > 1.3 * (sparse.array > 0).sum()
    covered = sparse.array > 0
    np.testing.assert_array_equal(filled.array[covered], sparse.array[covered])


def test_gil_is_released_while_compounding(sweep_arrays):
    """While the worker thread compounds, the main thread keeps running Python: the longest pause of
    its loop stays far below the compounding time (it would equal it if the GIL were held)."""
    frames, poses = sweep_arrays
    done = threading.Event()
    timing = {}

    def work():
        started = time.perf_counter()
        marus.compound(frames, poses, spacing=0.12, method="linear", fill_holes=True, backend="cpu")
        timing["compound_s"] = time.perf_counter() - started
        done.set()

    worker = threading.Thread(target=work)
    worker.start()
    last = time.perf_counter()
    longest_pause = 0.0
    while not done.is_set():
        now = time.perf_counter()
        longest_pause = max(longest_pause, now - last)
        last = now
    worker.join()
    assert timing["compound_s"] > 0.05, "the workload is too small to tell"
    assert longest_pause < 0.5 * timing["compound_s"], (
        f"main thread paused {longest_pause:.3f} s during a {timing['compound_s']:.3f} s compounding"
    )


def test_a_headless_gpu_run_prints_nothing_from_mesa():
    # Mesa's device-selection layer complains about XDG_RUNTIME_DIR on every headless GPU instance;
    # importing marus turns it off as the CLI does, unless the user configured it.
    env = {k: v for k, v in os.environ.items() if k not in ("XDG_RUNTIME_DIR", "NODEVICE_SELECT")}
    script = (
        "import numpy as np, marus\n"
        "frames = np.full((3, 20, 30), 100, np.uint8)\n"
        "poses = np.tile(np.eye(4), (3, 1, 1)); poses[:, 2, 3] = [0.0, 1.0, 2.0]\n"
        "print(marus.compound(frames, poses, spacing=1.0, backend='gpu').metadata['backend'])\n"
    )
    run = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True)
    if run.returncode != 0:
        if os.environ.get("MARUS_REQUIRE_GPU") == "1":
            pytest.fail(f"no GPU run: {run.stderr}")
        pytest.skip("no wgpu adapter on this machine")
    assert run.stdout.startswith("gpu"), run.stdout
    assert "XDG_RUNTIME_DIR" not in run.stderr, run.stderr
