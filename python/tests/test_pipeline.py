"""The pipeline from Python: plan on a rendered frame against its ground truth, registration and
calibration against known motions."""

import numpy as np
import pytest

import marus


def distance_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(np.einsum("pij,ij->pi", points[:, None, :] - a[None], ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=2).min(axis=1)


def random_rigid(rng, angle_deg: float, shift_mm: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    angle = np.deg2rad(angle_deg)
    transform = np.eye(4)
    transform[:3, :3] = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    transform[:3, 3] = rng.normal(size=3) * shift_mm
    return transform


def apply(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ transform[:3, :3].T + transform[:3, 3]


@pytest.mark.parametrize("seed, occluded", [(9101, False), (9102, True)])
def test_plan_follows_the_rendered_line(seed, occluded):
    frame = marus.synthetic_frame(seed, occluded=occluded)
    assert frame["rgb"].shape == (720, 1280, 3) and frame["depth"].dtype == np.uint16
    plan = marus.plan(frame["rgb"], frame["depth"], frame["ir"], frame["intrinsics"], step_mm=2.0)
    truth = frame["truth"]
    errors = distance_to_polyline(plan.trajectory_camera_mm, truth["line_camera_mm"])
    print(f"seed {seed}: trajectory error mean {errors.mean():.3f} mm, max {errors.max():.3f} mm; {plan}")
    assert errors.mean() < 0.8 and errors.max() < 4.0
    for marker in plan.markers_camera_mm:
        assert np.linalg.norm(truth["markers_camera_mm"] - marker, axis=1).min() < 1.5
    assert abs(plan.visible_fraction - truth["visible_fraction"]) < 0.08
    assert plan.poses.shape[1:] == (4, 4) and len(plan.poses) >= 10
    rotations = plan.poses[:, :3, :3]
    np.testing.assert_allclose(rotations @ rotations.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rotations.shape), atol=1e-9)
    seen = ~plan.pose_in_gap
    assert distance_to_polyline(plan.poses[seen, :3, 3], truth["line_camera_mm"]).max() < 2.0
    assert len(plan.pose_in_gap) == len(plan.poses)


def test_plan_accepts_a_camera_json_path_and_8_bit_ir(tmp_path):
    import json

    frame = marus.synthetic_frame(9103)
    path = tmp_path / "CAMERA.json"
    path.write_text(json.dumps(frame["intrinsics"]))
    ir8 = (frame["ir"] // 257).astype(np.uint8)
    from_path = marus.plan(frame["rgb"], frame["depth"], ir8, path)
    from_dict = marus.plan(frame["rgb"], frame["depth"], frame["ir"], frame["intrinsics"])
    assert len(from_path.markers_camera_mm) == len(from_dict.markers_camera_mm)
    assert np.abs(from_path.trajectory_camera_mm.mean(0) - from_dict.trajectory_camera_mm.mean(0)).max() < 0.5


def test_register_markers_recovers_the_motion_and_drops_a_slipped_marker():
    rng = np.random.default_rng(4)
    before = rng.uniform(-60, 60, size=(6, 3)) + [0, 0, 800]
    motion = random_rigid(rng, angle_deg=8.0, shift_mm=15.0)
    after = apply(motion, before) + rng.normal(scale=0.3, size=before.shape)
    result = marus.register_markers(before, after)
    assert result.decision == "resume" and result.excluded_markers == []
    probe = before.mean(axis=0)
    error = np.linalg.norm(apply(result.after_from_before, probe[None])[0] - apply(motion, probe[None])[0])
    assert error < 1.0, f"registration error {error:.3f} mm at the markers' centre"
    slipped = after.copy()
    slipped[2] += [12.0, 0.0, 0.0]
    robust = marus.register_markers(before, slipped)
    assert robust.excluded_markers == [2]
    assert robust.decision == "resume"
    paper = marus.register_markers(before, slipped, method="paper")
    assert paper.method == "paper" and paper.excluded_markers == []


def test_calibrate_points_recovers_base_from_camera_and_rejects_an_outlier():
    rng = np.random.default_rng(8)
    camera = rng.uniform(-200, 200, size=(12, 3)) + [0, 0, 900]
    base_from_camera = random_rigid(rng, angle_deg=40.0, shift_mm=300.0)
    base = apply(base_from_camera, camera) + rng.normal(scale=0.2, size=camera.shape)
    base[5] += [0.0, 25.0, 0.0]  # one mistouched corner
    result = marus.calibrate_points(camera, base)
    assert result.excluded == [5]
    assert result.rms_mm < 0.5
    np.testing.assert_allclose(result.base_from_camera[:3, :3], base_from_camera[:3, :3], atol=2e-3)
    np.testing.assert_allclose(result.base_from_camera[:3, 3], base_from_camera[:3, 3], atol=1.0)
