import numpy as np
import pytest

from fsd.config import ConfigError, apply_overrides, from_dict
from fsd.structures import Boxes3D, Frame, Sequence, inverse_se3, make_se3, quat_to_yaw, yaw_to_quat
from fsd.structures.se3 import quat_to_rotation


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def test_corners_of_axis_aligned_box():
    b = Boxes3D(np.array([[1.0, 2.0, 3.0, 4.0, 2.0, 1.0, 0.0]]))
    c = b.corners()[0]
    assert np.allclose(c.min(0), [-1, 1, 2.5]) and np.allclose(c.max(0), [3, 3, 3.5])
    assert np.allclose(c[0], [3, 3, 2.5])  # front-left bottom


def test_yaw_rotates_corners():
    b = Boxes3D(np.array([[0, 0, 0, 4.0, 2.0, 1.0, np.pi / 2]]))
    front = b.corners()[0, [0, 3]].mean(0)
    assert np.allclose(front[:2], [0, 2])


def test_transform_matches_corner_transform():
    rng = np.random.default_rng(0)
    t = np.concatenate([rng.normal(size=(5, 3)), rng.uniform(1, 4, (5, 3)), rng.uniform(-3, 3, (5, 1))], 1)
    b = Boxes3D(t)
    T = make_se3(_rot_z(0.7), np.array([3.0, -1.0, 0.5]))
    moved = b.transform(T)
    expect = b.corners() @ T[:3, :3].T + T[:3, 3]
    assert np.allclose(moved.corners(), expect)
    back = moved.transform(inverse_se3(T))
    assert np.allclose(back.corners(), b.corners())


def test_quaternion_round_trip():
    yaw = np.linspace(-3.1, 3.1, 13)
    assert np.allclose(quat_to_yaw(yaw_to_quat(yaw)), yaw)
    R = quat_to_rotation(yaw_to_quat(yaw))
    assert np.allclose(R, np.stack([_rot_z(a) for a in yaw]))


def test_kitti_round_trip_and_known_case():
    # KITTI: camera x right, y down, z forward; LiDAR x forward, y left, z up.
    cam_T_lidar = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1.0]])
    lidar_T_cam = inverse_se3(cam_T_lidar)
    # A car 10 m ahead, bottom 1.5 m below the camera; ry = 0 means heading along camera +x (right).
    b = Boxes3D.from_kitti_camera(
        np.array([[0, 1.5, 10.0]]), np.array([[1.5, 1.6, 4.0]]), np.array([0.0]), lidar_T_cam
    )
    assert np.allclose(b.center[0], [10, 0, -1.5 + 0.75])
    assert np.allclose(b.dims[0], [4.0, 1.6, 1.5])
    assert np.isclose(b.yaw[0], -np.pi / 2)  # camera +x (right) is LiDAR -y
    loc, hwl, ry = b.to_kitti_camera(cam_T_lidar)
    assert np.allclose(loc, [[0, 1.5, 10]]) and np.allclose(hwl, [[1.5, 1.6, 4.0]]) and np.allclose(ry, 0)


def test_bad_boxes_are_rejected():
    with pytest.raises(ValueError, match="shape"):
        Boxes3D(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="non-finite"):
        Boxes3D(np.full((1, 7), np.nan))
    assert len(Boxes3D(np.zeros(0))) == 0


def test_frame_validation_and_sequence_relative_pose():
    f = Frame(points=np.zeros((4, 4)), timestamp_ns=1, channels=("x", "y", "z", "intensity"))
    assert f.channel("intensity").shape == (4,)
    with pytest.raises(KeyError, match="elongation"):
        f.channel("elongation")
    with pytest.raises(ValueError, match="channels"):
        Frame(points=np.zeros((4, 4)), timestamp_ns=1)
    poses = np.stack([make_se3(_rot_z(0.1 * i), np.array([i, 0, 0.0])) for i in range(3)])
    seq = Sequence("log", np.array([10, 20, 30]), poses, loader=lambda t: f)
    rel = seq.relative_pose(30, 10)
    p_src = np.array([1.0, 2.0, 3.0, 1.0])
    assert np.allclose(poses[2] @ rel @ p_src, poses[0] @ p_src)


def test_config_overrides_and_errors():
    from dataclasses import dataclass, field

    @dataclass(frozen=True)
    class Inner:
        size: tuple[float, float] = (0.1, 0.2)
        name: str = "a"

    @dataclass(frozen=True)
    class Outer:
        inner: Inner = field(default_factory=Inner)
        steps: int = 3

    data = apply_overrides({}, ["inner.size=[1, 2]", "steps=5"])
    cfg = from_dict(Outer, data)
    assert cfg.inner.size == (1.0, 2.0) and cfg.steps == 5
    with pytest.raises(ConfigError, match="unknown key"):
        from_dict(Outer, {"stepz": 1})
    with pytest.raises(ConfigError, match="integer"):
        from_dict(Outer, {"steps": "many"})
    # YAML reads "2e-2" as a string: a float field still takes it; words stay an error
    assert from_dict(Outer, apply_overrides({}, ["inner.size=[2e-2, 1e1]"])).inner.size == (0.02, 10.0)
    with pytest.raises(ConfigError, match="number"):
        from_dict(Outer, {"inner": {"size": ["small", 1.0]}})
