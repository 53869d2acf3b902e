"""marus.compare: known values on synthetic volumes, and a real comparison against PLUS."""

import numpy as np
import pytest

import marus


def ramp(origin_x: float) -> marus.Volume:
    """20x10x5 voxels of 1 mm, value 10 + 3 x (never background)."""
    x = np.arange(20)
    array = np.broadcast_to(10 + 3 * x, (5, 10, 20)).astype(np.uint8)
    return marus.Volume(np.ascontiguousarray(array), spacing=1.0, origin=(origin_x, 0.0, 0.0))


def pattern() -> marus.Volume:
    rng = np.random.default_rng(11)
    array = np.zeros((6, 9, 12), np.uint8)
    array[1:-1, 1:-1, 1:-1] = rng.integers(1, 256, size=(4, 7, 10))
    return marus.Volume(array, spacing=(0.5, 0.5, 0.8), origin=(-3.0, 4.0, 1.5))


def test_identical_volumes():
    a = pattern()
    c = marus.compare(a, a)
    assert (c.mae, c.rmse, c.bias, c.max_abs_difference) == (0.0, 0.0, 0.0, 0.0)
    assert c.ncc == pytest.approx(1.0, abs=1e-12)
    assert c.within_tolerance == 1.0 and c.within_tolerance_all == 1.0
    assert c.overlap == c.covered_a == c.covered_b == 4 * 7 * 10
    assert c.coverage_a == pytest.approx(280 / (6 * 9 * 12))
    assert c.dice == 1.0 and c.jaccard == 1.0


@pytest.mark.parametrize("resampling", ["nearest", "linear"])
def test_copy_shifted_by_one_voxel(resampling):
    # b(p) = a(p - 1 mm): a - b = 3 grey levels on the 19 x-columns both cover.
    c = marus.compare(ramp(0.0), ramp(1.0), resampling=resampling)
    assert c.overlap == 950 and c.covered_a == 1000 and c.covered_b == 950
    assert c.mae == pytest.approx(3.0) and c.rmse == pytest.approx(3.0) and c.bias == pytest.approx(3.0)
    assert c.ncc == pytest.approx(1.0, abs=1e-12)
    assert c.within_tolerance == 0.0
    assert marus.compare(ramp(0.0), ramp(1.0), tolerance=3.0).within_tolerance == 1.0
    assert c.dice == pytest.approx(2 * 950 / 1950) and c.jaccard == pytest.approx(0.95)


def test_half_voxel_shift_interpolates():
    c = marus.compare(ramp(0.0), ramp(0.5))
    assert c.overlap == 950
    assert c.mae == pytest.approx(1.5) and c.rmse == pytest.approx(1.5)


def test_grid_choice_and_float_volumes():
    a = pattern()
    inverted = marus.Volume(300.0 - a.array.astype(np.float32), spacing=a.spacing, origin=a.origin)
    c = marus.compare(a, inverted, grid="b")
    assert c.covered_b == c.voxels  # 300 - 0 > 0 everywhere
    assert c.ncc == pytest.approx(-1.0, abs=1e-9)
    far = marus.Volume(np.zeros((2, 2, 2), np.uint8), origin=(1000.0, 0.0, 0.0))
    none = marus.compare(a, a, grid=far)
    assert none.overlap == 0 and none.mae is None and none.ncc is None
    assert "no overlap" in none.table()
    d = c.as_dict()
    assert d["ncc"] == c.ncc and d["overlap"] == c.overlap
    with pytest.raises(marus.ConfigError, match="grid"):
        marus.compare(a, a, grid="c")


def test_two_methods_on_the_spine_phantom_against_plus(plus_dir):
    """The comparison table researchers make: marus pnn and linear against PLUS's NN_MEAN output."""
    sequence = plus_dir / "SpinePhantomFreehand.igs.mha"
    config = plus_dir / "config" / "PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml"
    reference = marus.read_volume(plus_dir / "reference" / "VolumeReconstructorTestNNMEANvolumeRef.mha")
    pnn = marus.compound_plus(sequence, config, backend="cpu")
    linear = marus.compound_plus(sequence, config, method="linear", backend="cpu")
    same = marus.compare(pnn, reference, names=("marus pnn", "PLUS"))
    other = marus.compare(linear, reference, names=("marus linear", "PLUS"))
    print(same.table())
    print(other.table())
    assert same.within_tolerance_all >= 0.99 and same.ncc > 0.99
    # Trilinear splatting is a different method: it agrees less, but still correlates strongly.
    assert other.mae > same.mae
    assert 0.8 < other.ncc < same.ncc
