"""The arm's tree of frames (rakcd/core/robots/tree.py) against the models' forward kinematics:
the tool frame's pose equals the model's tip point and end rotation at random joints, for the
built-in arms, a URDF chain read with its own names, and the URDF generated for a DH arm read
back by yourdfpy."""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

import numpy as np
import pytest

from rakcd.core.robots.tree import quaternions, tree_from_urdf, tree_of, urdf_text
from rakcd.io.robots import load_robot


def _random_q(robot, k: int, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(robot.q_min, robot.q_max, size=(k, robot.n))


def _check_tool(robot, tree, qs) -> float:
    worst = 0.0
    for q in qs:
        kin = robot.kinematics(q)
        T = tree.poses(q)[tree.tool]
        worst = max(worst, float(np.abs(T[:3, 3] - kin.point(robot.tip_point)).max()),
                    float(np.abs(T[:3, :3] - kin.rotation).max()))
    return worst


@pytest.mark.parametrize("name", ["puma562", "puma562_dh", "puma562_extra_link", "iiwa14"])
def test_the_tool_frame_is_the_models_forward_kinematics(name: str) -> None:
    robot = load_robot(name)
    tree = tree_of(robot)
    assert tree.frames[0] == "base_link" and tree.tool == "tool0"
    assert [j.index for j in tree.joints if j.index >= 0] == list(range(robot.n))
    assert _check_tool(robot, tree, _random_q(robot, 20)) < 1e-12


def test_a_generated_urdf_reads_back_as_the_same_arm() -> None:
    pytest.importorskip("yourdfpy")
    robot = load_robot("puma562")
    text = urdf_text(tree_of(robot), robot)
    back = tree_from_urdf(text)
    assert back.base == "base_link" and back.tool == "tool0"
    assert _check_tool(robot, back, _random_q(robot, 20)) < 1e-8   # the file's 9 digits


def test_a_urdf_arm_keeps_its_own_link_names() -> None:
    pytest.importorskip("yourdfpy")
    try:
        erd = Path(importlib.metadata.distribution("example-robot-data").locate_file(
            "cmeel.prefix/share/example-robot-data/robots"))
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("needs example-robot-data (the test extra)")
    path = erd / "ur_description/urdf/ur5_robot.urdf"
    robot = load_robot(f"{path}:base_link:tool0")
    tree = tree_from_urdf(path.read_text(), "base_link", "tool0", source=str(path))
    assert tree.base == "base_link" and tree.tool == "tool0"
    assert any(j.index < 0 for j in tree.joints)          # the fixed joints stay fixed joints
    assert {"shoulder_link", "wrist_3_link"} <= set(tree.frames)
    worst = 0.0
    for q in _random_q(robot, 10):
        kin = robot.kinematics(q)
        T = tree.poses(q)[tree.tool]
        worst = max(worst, float(np.abs(T[:3, 3] - kin.point("tip")).max()))
    assert worst < 1e-12


def test_quaternions_turn_vectors_as_their_matrices() -> None:
    rng = np.random.default_rng(1)
    from rakcd.core.robots.tree import axis_rotations
    axes = rng.normal(size=(50, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    R = np.array([axis_rotations(a, [t])[0] for a, t in zip(axes, rng.uniform(-3.1, 3.1, 50))])
    q = quaternions(R)
    v = np.array([0.3, -0.2, 0.9])
    for Rk, (x, y, z, w) in zip(R, q):
        u = np.array([x, y, z])
        rotated = v + 2 * w * np.cross(u, v) + 2 * np.cross(u, np.cross(u, v))
        assert np.allclose(rotated, Rk @ v, atol=1e-12) and w >= 0


def test_one_rows_quaternion_transforms_are_the_matrices() -> None:
    robot = load_robot("iiwa14")
    tree = tree_of(robot)
    for q in _random_q(robot, 10):
        fast = tree.quaternion_transforms(q)
        slow = tree.transforms(q[None, :])
        for (j, p, qu), (j2, R, p2) in zip(fast, slow):
            assert j is j2 and np.allclose(p, p2[0], atol=1e-15)
            ref = quaternions(R)[0]
            assert np.allclose(qu, ref, atol=1e-12) or np.allclose(qu, -ref, atol=1e-12)
