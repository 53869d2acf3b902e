"""Bad input gives clear Python exceptions naming the argument or file, never a crash."""

import numpy as np
import pytest

import marus


def test_wrong_frame_dtype_names_the_argument(sweep_arrays):
    frames, poses = sweep_arrays
    with pytest.raises(ValueError, match=r"frames: expected a uint8 array of shape \(N, H, W\), got a float32 array of shape \(40, 48, 64\)"):
        marus.compound(frames.astype(np.float32), poses, spacing=0.5)
    with pytest.raises(ValueError, match=r"frames: expected a uint8 array .* got a list"):
        marus.compound(frames.tolist(), poses, spacing=0.5)
    with pytest.raises(ValueError, match=r"frames: .*shape \(48, 64\)"):
        marus.compound(frames[0], poses, spacing=0.5)


def test_wrong_pose_shape_names_the_argument(sweep_arrays):
    frames, poses = sweep_arrays
    with pytest.raises(ValueError, match=r"reference_from_image: expected a float array of shape \(40, 4, 4\), got a float64 array of shape \(40, 3, 4\)"):
        marus.compound(frames, poses[:, :3, :], spacing=0.5)
    with pytest.raises(ValueError, match=r"reference_from_image: .*shape \(39, 4, 4\)"):
        marus.compound(frames, poses[:-1], spacing=0.5)
    with pytest.raises(ValueError, match="reference_from_image"):
        marus.compound(frames, np.array(["a"] * 640).reshape(40, 4, 4), spacing=0.5)


def test_lists_and_non_contiguous_arrays_are_accepted(sweep_arrays):
    frames, poses = sweep_arrays
    reference = marus.compound(frames, poses, spacing=0.5, backend="cpu")
    fortran = np.asfortranarray(frames)
    assert not fortran.flags["C_CONTIGUOUS"]
    np.testing.assert_array_equal(marus.compound(fortran, poses, spacing=0.5, backend="cpu").array, reference.array)
    as_lists = marus.compound(frames, poses.tolist(), spacing=[0.5, 0.5, 0.5], backend="cpu")
    np.testing.assert_array_equal(as_lists.array, reference.array)


def test_bad_keywords_are_config_errors(sweep_arrays):
    frames, poses = sweep_arrays
    with pytest.raises(marus.ConfigError, match="method='splat'"):
        marus.compound(frames, poses, spacing=0.5, method="splat")
    with pytest.raises(ValueError, match="compounding='median'"):
        marus.compound(frames, poses, spacing=0.5, compounding="median")
    with pytest.raises(marus.ConfigError, match="backend='tpu'"):
        marus.compound(frames, poses, spacing=0.5, backend="tpu")
    with pytest.raises(marus.ConfigError, match="spacing is required"):
        marus.compound(frames, poses)
    with pytest.raises(marus.ConfigError, match="spacing must be finite and positive"):
        marus.compound(frames, poses, spacing=-1.0)
    with pytest.raises(marus.ConfigError, match=r"fill_holes\[0\]: \"number_of_sticks_to_use\" is required"):
        marus.compound(frames, poses, spacing=0.5, fill_holes=[{"type": "STICK", "stick_length_limit": 9}])
    with pytest.raises(marus.ConfigError, match="unknown key 'radius'"):
        marus.compound(frames, poses, spacing=0.5, fan={"angles_deg": (-30, 30), "radius": 3})
    with pytest.raises(marus.ConfigError, match="StickLengthLimit"):
        marus.compound(frames, poses, spacing=0.5, fill_holes=[{"type": "STICK", "stick_length_limit": 99, "number_of_sticks_to_use": 1}])
    with pytest.raises(marus.ConfigError, match="vnn"):
        marus.compound(frames, poses, spacing=0.5, method="vnn", compounding="max")
    with pytest.raises(ValueError, match=r"corrections\[1\]: expected a rigid"):
        marus.compound(frames, poses, spacing=0.5, corrections={1: np.diag([2.0, 1.0, 1.0, 1.0])})
    with pytest.raises(marus.CompoundError, match="over the cap"):
        marus.compound(frames, poses, spacing=0.0005, backend="cpu")


def test_files_missing_or_corrupt(tmp_path, plus_dir):
    missing = tmp_path / "nothing.mha"
    with pytest.raises(FileNotFoundError, match="nothing.mha"):
        marus.read_volume(missing)
    with pytest.raises(FileNotFoundError, match="nothing.mha"):
        marus.read_sequence(missing)
    corrupt = tmp_path / "corrupt.mha"
    corrupt.write_bytes(b"ObjectType = Image\nNDims = 3\nDimSize = 10 10 10\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n" + b"\0" * 20)
    with pytest.raises(marus.FormatError, match="corrupt.mha.*truncated|corrupt.mha"):
        marus.read_volume(corrupt)
    with pytest.raises(marus.FormatError, match="extension"):
        marus.Volume(np.zeros((2, 2, 2), np.uint8)).write(tmp_path / "volume.png")
    with pytest.raises(marus.ConfigError, match="no VolumeReconstruction"):
        bare = tmp_path / "bare.xml"
        bare.write_text('<PlusConfiguration version="2.1"><CoordinateDefinitions/></PlusConfiguration>')
        marus.compound_plus(plus_dir / "SpinePhantomFreehand.igs.mha", bare)


def test_volume_and_compounder_arguments():
    with pytest.raises(ValueError, match=r"array: expected a 3-D uint8, float32 or float64 array .* got a int32 array"):
        marus.Volume(np.zeros((2, 2, 2), np.int32))
    with pytest.raises(ValueError, match="spacing"):
        marus.Volume(np.zeros((2, 2, 2), np.uint8), spacing=(1.0, 2.0))
    with pytest.raises(marus.ConfigError, match="spacing must be finite and positive"):
        marus.Volume(np.zeros((2, 2, 2), np.uint8), spacing=0.0)
    with pytest.raises(marus.ConfigError, match="not a rotation"):
        marus.Volume(np.zeros((2, 2, 2), np.uint8), direction=np.diag([1.0, 1.0, -1.0]))
    live = marus.Compounder(extent={"origin": (0, 0, 0), "dims": (8, 8, 8)}, spacing=1.0, backend="cpu")
    with pytest.raises(ValueError, match=r"image: expected a uint8 array of shape \(H, W\)"):
        live.add_frame(np.zeros((4, 4), np.uint16), np.eye(4))
    with pytest.raises(ValueError, match="reference_from_image: expected a 4x4"):
        live.add_frame(np.zeros((4, 4), np.uint8), np.eye(3))
    with pytest.raises(ValueError, match="reference_from_image: element 0 is NaN"):
        live.add_frame(np.zeros((4, 4), np.uint8), np.full((4, 4), np.nan))
    assert live.add_frame(np.zeros((4, 4), np.uint8), np.eye(4), valid=False) is False
    with pytest.raises(marus.ConfigError, match="fixed extent|origin"):
        marus.Compounder(extent={"dims": (8, 8, 8)}, spacing=1.0)


def test_pipeline_errors():
    with pytest.raises(ValueError, match=r"before: expected a float array of shape \(N, 3\)"):
        marus.register_markers(np.zeros((5, 2)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="after: 4 markers for the 5 of before"):
        marus.register_markers(np.zeros((5, 3)), np.zeros((4, 3)))
    with pytest.raises(marus.PipelineError):
        marus.register_markers(np.zeros((5, 3)), np.zeros((5, 3)))
    with pytest.raises(marus.PipelineError):
        marus.calibrate_points(np.zeros((3, 3)), np.zeros((3, 3)))
    frame = marus.synthetic_frame(1)
    with pytest.raises(ValueError, match=r"depth: expected a uint16 array"):
        marus.plan(frame["rgb"], frame["depth"].astype(np.float32), frame["ir"], frame["intrinsics"])
    small = dict(frame["intrinsics"], width=640, height=360)
    with pytest.raises(ValueError, match="rgb: expected a uint8 .* of 640x360 pixels"):
        marus.plan(frame["rgb"], frame["depth"], frame["ir"], small)
    with pytest.raises(marus.PipelineError, match="fx"):
        marus.plan(frame["rgb"], frame["depth"], frame["ir"], dict(frame["intrinsics"], fx=0.0))
    with pytest.raises(marus.PipelineError, match="marker"):
        marus.plan(frame["rgb"], frame["depth"], np.zeros_like(frame["ir"]), frame["intrinsics"])
