"""PLUS sequences: reading the SpinePhantom recording with its config, writing and reading back."""

import numpy as np
import pytest

import marus

NN_MEAN = "PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml"

# ImageToProbe of the SpinePhantom configs (CoordinateDefinitions), PLUS row-major.
IMAGE_TO_PROBE = np.array(
    [
        [-0.00157821, 0.0785919, -0.00803285, 15.3978],
        [-0.0839128, 0.00372697, 0.0153803, 49.5705],
        [0.0159024, 0.00714276, 0.0803604, -8.63446],
        [0, 0, 0, 1],
    ]
)


def test_spine_phantom_reads_with_the_plus_chain(plus_dir):
    sweep = marus.read_sequence(plus_dir / "SpinePhantomFreehand.igs.mha", config=plus_dir / "config" / NN_MEAN)
    assert len(sweep) == 21
    assert sweep.frames.shape == (21, 616, 820) and sweep.frames.dtype == np.uint8
    assert sweep.reference_from_image.shape == (21, 4, 4)
    assert sweep.valid.all()
    assert set(sweep.transforms) == {"ProbeToTracker", "ReferenceToTracker", "StylusToTracker"}
    # ImageToReference = inverse(ReferenceToTracker) * ProbeToTracker * ImageToProbe, per frame.
    for i in range(21):
        expected = np.linalg.inv(sweep.transforms["ReferenceToTracker"][i]) @ sweep.transforms["ProbeToTracker"][i] @ IMAGE_TO_PROBE
        np.testing.assert_allclose(sweep.reference_from_image[i], expected, rtol=0, atol=1e-9)
    assert np.all(np.diff(sweep.timestamps) > 0)
    assert sweep.transform_status["ProbeToTracker"] == ["OK"] * 21
    assert sweep.frames.mean() > 10  # real B-mode content, not blank frames


def test_without_the_config_the_sequence_is_read_and_its_poses_left_unresolved(plus_dir):
    # PLUS's own recording needs the config's ImageToProbe to reach ImageToReference: reading must
    # still give every frame, time and transform, with the poses marked unknown and the reason said.
    with_config = marus.read_sequence(plus_dir / "SpinePhantomFreehand.igs.mha", config=plus_dir / "config" / NN_MEAN)
    sweep = marus.read_sequence(plus_dir / "SpinePhantomFreehand.igs.mha")
    assert len(sweep) == 21
    np.testing.assert_array_equal(sweep.frames, with_config.frames)
    np.testing.assert_array_equal(sweep.timestamps, with_config.timestamps)
    for name in ("ProbeToTracker", "ReferenceToTracker", "StylusToTracker"):
        np.testing.assert_array_equal(sweep.transforms[name], with_config.transforms[name])
    assert np.isnan(sweep.reference_from_image).all()
    assert not sweep.valid.any()
    assert len(sweep.warnings) == 1 and "no transform path from Image to Reference" in sweep.warnings[0]
    assert "config=" in sweep.warnings[0]


def test_with_a_config_an_unreachable_pose_is_an_error(plus_dir):
    # Asking for a transform the config cannot complete is a request that fails, not a warning.
    with pytest.raises(marus.FormatError, match="no transform path from Image to Nowhere"):
        marus.read_sequence(
            plus_dir / "SpinePhantomFreehand.igs.mha",
            config=plus_dir / "config" / NN_MEAN,
            image_to_reference="ImageToNowhere",
        )


def test_spine_phantom_round_trips_through_write(plus_dir, tmp_path):
    config = plus_dir / "config" / NN_MEAN
    sweep = marus.read_sequence(plus_dir / "SpinePhantomFreehand.igs.mha", config=config)
    path = tmp_path / "copy.igs.mha"
    sweep.write(path)
    again = marus.read_sequence(path, config=config)
    np.testing.assert_array_equal(again.frames, sweep.frames)
    np.testing.assert_array_equal(again.timestamps, sweep.timestamps)
    for name in ("ProbeToTracker", "ReferenceToTracker"):
        np.testing.assert_array_equal(again.transforms[name], sweep.transforms[name])
    assert set(again.transforms) == set(sweep.transforms)
    np.testing.assert_array_equal(again.reference_from_image, sweep.reference_from_image)
    np.testing.assert_array_equal(again.valid, sweep.valid)


def test_sweep_from_arrays_round_trips(sweep_arrays, tmp_path):
    frames, poses = sweep_arrays
    n = len(frames)
    segments = (np.arange(n) >= n // 2).astype(np.uint32)
    valid = np.ones(n, dtype=bool)
    valid[3] = False
    timestamps = 100.0 + 0.02 * np.arange(n)
    sweep = marus.Sweep(frames, poses, timestamps=timestamps, valid=valid, segments=segments)
    assert sweep.frames is frames
    path = tmp_path / "synthetic.mha"
    sweep.write(path)
    back = marus.read_sequence(path)
    np.testing.assert_array_equal(back.frames, frames)
    np.testing.assert_array_equal(back.reference_from_image[valid], poses[valid])
    np.testing.assert_array_equal(back.segments, segments)
    np.testing.assert_array_equal(back.valid, valid)
    np.testing.assert_array_equal(back.timestamps, timestamps)
    assert back.transform_status["ImageToReference"][3] == "INVALID"
