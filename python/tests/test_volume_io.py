"""Volumes through SimpleITK and pynrrd: what marus writes opens there with the same voxels and
geometry, and what they write reads here the same way."""

import numpy as np
import nrrd
import pytest
import SimpleITK as sitk

import marus

# A rotation that is not axis-aligned, so a transposed direction matrix would be caught.
DIRECTION = np.array(
    [
        [0.9362934, -0.2896295, 0.1986693],
        [0.3129918, 0.9447025, -0.0978434],
        [-0.1593451, 0.1537920, 0.9751703],
    ]
)
DIRECTION, _ = np.linalg.qr(DIRECTION)  # exactly orthonormal
if np.linalg.det(DIRECTION) < 0:
    DIRECTION[:, 2] *= -1
ORIGIN = np.array([-74.25, 165.5, 29.125])
SPACING = np.array([0.5, 0.25, 0.75])


def test_volume_array_is_zyx_and_geometry_round_trips():
    array = np.arange(4 * 5 * 6, dtype=np.uint8).reshape(4, 5, 6)
    volume = marus.Volume(array, spacing=SPACING, origin=ORIGIN, direction=DIRECTION)
    assert volume.dims == (6, 5, 4)
    assert volume.shape == (4, 5, 6)
    assert volume.array is array  # kept, not copied
    np.testing.assert_array_equal(volume.origin, ORIGIN)
    np.testing.assert_array_equal(volume.spacing, SPACING)
    np.testing.assert_allclose(volume.direction, DIRECTION, atol=0)
    # Voxel (x=2, y=3, z=1) in mm.
    p = volume.reference_from_volume @ np.array([2.0, 3.0, 1.0, 1.0])
    np.testing.assert_allclose(p[:3], ORIGIN + DIRECTION @ (SPACING * [2, 3, 1]), atol=1e-12)


@pytest.mark.parametrize("extension", ["mha", "nrrd"])
@pytest.mark.parametrize("dtype", [np.uint8, np.float32, np.float64])
def test_marus_writes_what_simpleitk_reads(tmp_path, extension, dtype):
    rng = np.random.default_rng(3)
    array = (rng.random((7, 9, 11)) * 250).astype(dtype)
    path = tmp_path / f"volume.{extension}"
    marus.Volume(array, spacing=SPACING, origin=ORIGIN, direction=DIRECTION).write(path)
    image = sitk.ReadImage(str(path))
    np.testing.assert_array_equal(sitk.GetArrayFromImage(image), array)
    assert sitk.GetArrayFromImage(image).dtype == np.dtype(dtype)
    np.testing.assert_allclose(image.GetOrigin(), ORIGIN, atol=1e-12)
    np.testing.assert_allclose(image.GetSpacing(), SPACING, atol=1e-12)
    np.testing.assert_allclose(np.reshape(image.GetDirection(), (3, 3)), DIRECTION, atol=1e-12)
    # The voxel-to-physical map agrees on a voxel far from the origin.
    index = (10, 8, 6)
    np.testing.assert_allclose(
        image.TransformIndexToPhysicalPoint(index),
        ORIGIN + DIRECTION @ (SPACING * np.array(index)),
        atol=1e-9,
    )


def test_marus_writes_what_pynrrd_reads(tmp_path):
    array = np.arange(3 * 4 * 5, dtype=np.uint8).reshape(3, 4, 5)
    path = tmp_path / "volume.nrrd"
    marus.Volume(array, spacing=SPACING, origin=ORIGIN, direction=DIRECTION).write(path, compress=False)
    data, header = nrrd.read(str(path), index_order="C")
    np.testing.assert_array_equal(data, array)
    assert header["space"] == "left-posterior-superior"
    np.testing.assert_allclose(header["space origin"], ORIGIN, atol=1e-12)
    # pynrrd lists one row per axis: row i = direction of axis i times its spacing.
    np.testing.assert_allclose(header["space directions"], (DIRECTION * SPACING).T, atol=1e-12)


@pytest.mark.parametrize("extension", ["mha", "nrrd"])
def test_simpleitk_writes_what_marus_reads(tmp_path, extension):
    rng = np.random.default_rng(5)
    array = rng.integers(0, 256, size=(6, 8, 10), dtype=np.uint8)
    image = sitk.GetImageFromArray(array)
    image.SetOrigin(tuple(ORIGIN))
    image.SetSpacing(tuple(SPACING))
    image.SetDirection(tuple(DIRECTION.flatten()))
    path = tmp_path / f"sitk.{extension}"
    sitk.WriteImage(image, str(path), useCompression=True)
    volume = marus.read_volume(path)
    np.testing.assert_array_equal(volume.array, array)
    np.testing.assert_allclose(volume.origin, ORIGIN, atol=1e-12)
    np.testing.assert_allclose(volume.spacing, SPACING, atol=1e-12)
    np.testing.assert_allclose(volume.direction, DIRECTION, atol=1e-9)


def test_simpleitk_float_volume_reads_as_float_or_clamped_uint8(tmp_path):
    array = np.linspace(-20.0, 300.0, 4 * 5 * 6, dtype=np.float32).reshape(4, 5, 6)
    image = sitk.GetImageFromArray(array)
    image.SetSpacing((0.5, 0.5, 0.5))
    path = tmp_path / "float.mha"
    sitk.WriteImage(image, str(path))
    as_float = marus.read_volume(path, as_float=True)
    assert as_float.array.dtype == np.float64
    np.testing.assert_array_equal(as_float.array, array.astype(np.float64))
    as_u8 = marus.read_volume(path)
    assert as_u8.array.dtype == np.uint8
    np.testing.assert_array_equal(as_u8.array, np.clip(np.round(array), 0, 255).astype(np.uint8))
    assert "conversion" in as_u8.metadata


def test_pynrrd_writes_what_marus_reads(tmp_path):
    array = np.arange(2 * 3 * 4, dtype=np.uint8).reshape(2, 3, 4)  # [z, y, x]
    header = {
        "space": "left-posterior-superior",
        "space origin": ORIGIN,
        "space directions": (DIRECTION * SPACING).T,
        "kinds": ["domain", "domain", "domain"],
        "encoding": "gzip",
    }
    path = tmp_path / "pynrrd.nrrd"
    nrrd.write(str(path), array, header, index_order="C")
    volume = marus.read_volume(path)
    np.testing.assert_array_equal(volume.array, array)
    np.testing.assert_allclose(volume.origin, ORIGIN, atol=1e-12)
    np.testing.assert_allclose(volume.spacing, SPACING, atol=1e-12)
    np.testing.assert_allclose(volume.direction, DIRECTION, atol=1e-9)


def test_plus_reference_volume_geometry_matches_simpleitk(plus_dir):
    path = plus_dir / "reference" / "VolumeReconstructorTestNNMEANvolumeRef.mha"
    ours = marus.read_volume(path)
    image = sitk.ReadImage(str(path))
    np.testing.assert_array_equal(ours.array, sitk.GetArrayFromImage(image))
    np.testing.assert_allclose(ours.origin, image.GetOrigin(), atol=1e-9)
    np.testing.assert_allclose(ours.spacing, image.GetSpacing(), atol=1e-12)
