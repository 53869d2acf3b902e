"""The vessel's surface: marus.isosurface of a label volume is a closed, outward mesh of the right
size, and the .vtk and .stl files it writes open in VTK's own readers (the Python `vtk` package) with
every point and triangle, no boundary and no non-manifold edge."""

import numpy as np
import pytest

# VTK's readers and filters only (the `vtk` wheel, installed by scripts/python-tests.sh); its rendering
# modules, which need libGL, are not loaded.
from vtkmodules.vtkFiltersCore import vtkFeatureEdges
from vtkmodules.vtkIOGeometry import vtkSTLReader
from vtkmodules.vtkIOLegacy import vtkPolyDataReader

import marus


def tube_volume(radius_mm=3.0, spacing=0.5):
    """A uint8 label of a tube along x through the whole volume, 255 inside."""
    nz, ny, nx = 30, 32, 60
    z, y, _ = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    r = np.hypot((y - 15.5) * spacing, (z - 14.5) * spacing)
    array = np.where(r < radius_mm, 255, 0).astype(np.uint8)
    return marus.Volume(array, spacing=spacing, origin=(-12.0, 4.0, 30.0))


def test_isosurface_of_a_tube_is_closed_outward_and_of_its_volume():
    volume = tube_volume()
    vertices, faces = marus.isosurface(volume)
    assert vertices.dtype == np.float64 and vertices.shape[1] == 3
    assert faces.dtype == np.uint32 and faces.shape[1] == 3
    # Every edge used once in each direction: closed and consistently wound.
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    forward = {tuple(e) for e in edges.tolist()}
    assert len(forward) == len(edges)
    assert all((b, a) in forward for a, b in forward)
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    enclosed = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    # Capped half a voxel beyond the first and last voxel centres: 30 mm long.
    expected = np.pi * 3.0**2 * 30.0
    assert abs(enclosed - expected) / expected < 0.06, (enclosed, expected)
    # The tube's axis in reference mm: y = 4 + 15.5 * 0.5, z = 30 + 14.5 * 0.5.
    r = np.hypot(vertices[:, 1] - 11.75, vertices[:, 2] - 37.25)
    side = (vertices[:, 0] > -11.0) & (vertices[:, 0] < 16.5)
    assert np.abs(r[side] - 3.0).max() < 0.5


def feature_edges(polydata):
    edges = vtkFeatureEdges()
    edges.SetInputData(polydata)
    edges.BoundaryEdgesOn()
    edges.NonManifoldEdgesOn()
    edges.FeatureEdgesOff()
    edges.ManifoldEdgesOff()
    edges.Update()
    return edges.GetOutput().GetNumberOfCells()


@pytest.mark.parametrize("suffix", [".vtk", ".stl"])
def test_mesh_files_open_in_vtk_with_every_triangle_and_no_open_edge(tmp_path, suffix):
    path = tmp_path / f"tube{suffix}"
    vertices, faces = marus.isosurface(tube_volume(), path=path)
    reader = vtkPolyDataReader() if suffix == ".vtk" else vtkSTLReader()
    reader.SetFileName(str(path))
    reader.Update()
    polydata = reader.GetOutput()
    assert polydata.GetNumberOfCells() == len(faces)
    if suffix == ".vtk":
        assert polydata.GetNumberOfPoints() == len(vertices)
        assert "SPACE=LPS" in reader.GetHeader()
    else:
        # STL repeats shared vertices per triangle; VTK's reader merges them back.
        assert polydata.GetNumberOfPoints() == len(vertices)
    assert feature_edges(polydata) == 0
    bounds = polydata.GetBounds()
    assert np.allclose(bounds[2:], [11.75 - 3.0, 11.75 + 3.0, 37.25 - 3.0, 37.25 + 3.0], atol=0.3)


def test_isosurface_refuses_a_float_volume_naming_the_dtype_it_needs():
    volume = marus.Volume(np.zeros((4, 4, 4), dtype=np.float32))
    with pytest.raises(marus.ConfigError, match="uint8"):
        marus.isosurface(volume)


def speckle_frames(count=5, radius_px=12):
    """B-mode-like frames (Rayleigh speckle, 200 rows x 150 columns at 0.25 mm) with a dark lumen
    of radius_px moving 1 px a frame, and the true masks."""
    rng = np.random.default_rng(7)
    rows, cols = np.mgrid[0:200, 0:150]
    frames, truth = [], []
    for k in range(count):
        tissue = np.clip(rng.rayleigh(60.0, size=(200, 150)) + 40, 0, 255)
        lumen = np.hypot(rows - 90, cols - (70 + k)) < radius_px
        frame = np.where(lumen, rng.integers(0, 6, size=(200, 150)), tissue)
        frames.append(frame.astype(np.uint8))
        truth.append(lumen)
    return np.stack(frames), np.stack(truth)


def test_segment_finds_the_lumen_in_each_frame_with_its_confidence():
    frames, truth = speckle_frames()
    masks, confidence = marus.segment(frames, pixel_mm=(0.25, 0.25))
    assert masks.shape == frames.shape and masks.dtype == np.uint8
    assert confidence.shape == (len(frames),)
    for mask, lumen, c in zip(masks, truth, confidence):
        found = mask == 255
        dice = 2 * (found & lumen).sum() / (found.sum() + lumen.sum())
        assert dice >= 0.9, dice
        assert 0.5 < c <= 1.0, c
    # A frame of tissue only: nothing found, confidence 0.
    empty, c = marus.segment(frames[:1] * 0 + 120, pixel_mm=(0.25, 0.25))
    assert empty.max() == 0 and c[0] == 0.0


def test_segment_names_a_frames_array_of_the_wrong_shape():
    with pytest.raises(ValueError, match="frames"):
        marus.segment(np.zeros((4, 4), dtype=np.uint8), pixel_mm=(0.25, 0.25))
