"""Module geometry (model/geometry.py): shapes, frames and poses, without the twin's world."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vmcbraid.model.geometry import (
    LEVEL_FRAMES,
    LEVEL_GEOMETRY,
    Placement,
    arm_rotation,
    leaf_frame,
    lean_rotation,
    pose_of,
    poses_of,
    shade_axes,
    tip_of,
)


def test_an_upright_module_has_its_tips_at_the_splayed_arms():
    g = LEVEL_GEOMETRY["L0"]
    pose = pose_of(Placement("RPN1", "L0", position=(1.0, 2.0, 0.0)))
    s = math.sin(math.radians(g.splay)) * g.arm
    z = g.stem + math.cos(math.radians(g.splay)) * g.arm
    assert np.allclose(tip_of(pose, g, 1), [1.0 - s, 2.0, z])  # leaf 1 on the -x side
    assert np.allclose(tip_of(pose, g, 2), [1.0 + s, 2.0, z])
    assert z == pytest.approx(g.height)


def test_a_child_stands_on_its_parents_tip_along_the_arm():
    poses = poses_of(
        {
            "RPN1": Placement("RPN1", "L0"),
            "RPN2": Placement("RPN2", "L1", mount=("RPN1", 2)),
        }
    )
    g0, g1 = LEVEL_GEOMETRY["L0"], LEVEL_GEOMETRY["L1"]
    assert np.allclose(poses["RPN2"].origin, tip_of(poses["RPN1"], g0, 2))
    stem = poses["RPN2"].R[:, 2]
    assert np.allclose(stem, (poses["RPN1"].R @ arm_rotation(2, g0.splay))[:, 2])
    pos, R = leaf_frame(poses["RPN2"], g1, 1)
    assert np.allclose(pos, tip_of(poses["RPN2"], g1, 1)) and np.allclose(R.T @ R, np.eye(3))


def test_lean_and_turn_rotate_about_the_mount():
    upright = pose_of(Placement("A", "L2"))
    leaned = pose_of(Placement("A", "L2", lean=90.0, lean_azimuth=0.0))  # towards +x, the leaf 2 side
    assert np.allclose(upright.R, np.eye(3))
    assert np.allclose(leaned.R[:, 2], [1.0, 0.0, 0.0])
    assert np.allclose(lean_rotation(90.0, 0.0), leaned.R)
    turned = pose_of(Placement("A", "L2", turn=90.0))
    assert np.allclose(turned.R[:, 0], [0.0, 1.0, 0.0])  # its x axis (leaf 2's side) turned to +y


def test_a_module_whose_mount_is_gone_stands_on_the_floor():
    poses = poses_of({"RPN3": Placement("RPN3", "L2", mount=("RPN9", 1), position=(0.5, 0.0, 0.0))})
    assert np.allclose(poses["RPN3"].origin, [0.5, 0.0, 0.0]) and np.allclose(poses["RPN3"].R, np.eye(3))
    with pytest.raises(ValueError, match="mount's level"):
        pose_of(Placement("RPN3", "L2", mount=("RPN1", 1)), poses["RPN3"])


def test_level_frames_are_read_only_and_match_the_arm_rotations():
    for level, f in LEVEL_FRAMES.items():
        g = LEVEL_GEOMETRY[level]
        assert np.array_equal(f.arms[0], arm_rotation(1, g.splay)) and np.array_equal(
            f.arms[1], arm_rotation(2, g.splay)
        )
        assert not f.arms.flags.writeable and not f.normals.flags.writeable
        assert np.allclose(np.linalg.norm(f.normals, axis=2), 1.0)


@pytest.mark.parametrize("normal", [(1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.3, -0.5, 0.8)])
def test_shade_axes_are_orthonormal_with_v_towards_up(normal):
    n, u, v = shade_axes(normal)
    assert np.allclose(np.array([n, u, v]) @ np.array([n, u, v]).T, np.eye(3))
    if abs(n[2]) < 0.999:
        assert v[2] > 0.0
    else:
        assert np.allclose(v, [0.0, 1.0, 0.0])  # lying flat: v along +y
