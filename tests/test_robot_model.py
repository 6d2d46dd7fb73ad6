"""The iiwa 7 model: published limits, and Pinocchio and PyBullet agreeing on every tool frame."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from dpaftg_ctrl.robot_model import TOOL_FRAMES, RobotModel, pose_matrix, urdf_path

DEG = math.pi / 180


def test_limits_equal_kukas_figures():
    lim = RobotModel().limits
    np.testing.assert_allclose(lim.q_max, np.array([170, 120, 170, 120, 170, 120, 175]) * DEG, atol=1e-9)
    np.testing.assert_allclose(lim.q_min, -lim.q_max, atol=1e-12)
    np.testing.assert_allclose(lim.qd_max, np.array([98, 98, 100, 130, 140, 180, 180]) * DEG, atol=1e-9)
    np.testing.assert_allclose(lim.tau_max, [176, 176, 110, 110, 110, 40, 40])


def test_zero_configuration_matches_the_dh_offsets():
    m = RobotModel()
    m.update(np.zeros(7))
    # d1 = 0.34 (A2), d3 = 0.40 (A4), d5 = 0.40 (A6), d7 = 0.126 (flange)
    joints = {2: 0.34, 4: 0.74, 6: 1.14}
    for j, z in joints.items():
        np.testing.assert_allclose(m.data.oMi[j].translation, [0, 0, z], atol=1e-12)
    np.testing.assert_allclose(m.frame_position("iiwa_flange"), [0, 0, 1.266], atol=1e-12)


def test_axes_follow_z_y_z_minus_y_z_y_z():
    m = RobotModel()
    m.update(np.zeros(7))
    jac = m.frame_jacobian("iiwa_flange")
    expected = [[0, 0, 1], [0, 1, 0], [0, 0, 1], [0, -1, 0], [0, 0, 1], [0, 1, 0], [0, 0, 1]]
    np.testing.assert_allclose(jac[3:].T, expected, atol=1e-12)


def test_frame_rotation_and_position_are_the_parts_of_frame_pose():
    base = pose_matrix([0.3, -0.2, 0.1], [0.0, 0.0, 0.7])
    m = RobotModel(base)
    m.update(np.random.default_rng(3).uniform(-1, 1, 7))
    for frame in TOOL_FRAMES:
        pose = m.frame_pose(frame)
        np.testing.assert_array_equal(m.frame_rotation(frame), pose[:3, :3])
        np.testing.assert_array_equal(m.frame_rotation(m.frame_id(frame)), pose[:3, :3])
        np.testing.assert_array_equal(m.frame_position(frame), pose[:3, 3])


def test_jacobian_matches_finite_differences():
    m = RobotModel(pose_matrix([0.1, -0.4, 0.02], [0.0, 0.0, 0.7]))
    rng = np.random.default_rng(3)
    q = m.random_configuration(rng, 0.2)
    m.update(q)
    jac = m.frame_jacobian("chisel_tip")[:3]
    p0 = m.frame_position("chisel_tip")
    eps = 1e-7
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = eps
        m.update(q + dq)
        np.testing.assert_allclose((m.frame_position("chisel_tip") - p0) / eps, jac[:, i], atol=1e-5)
        m.update(q)


@pytest.fixture(scope="module")
def bullet():
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(cid)


def test_pinocchio_and_pybullet_agree_on_tool_frames(bullet):
    base = pose_matrix([0.2, -0.45, 0.1], [0.0, 0.0, 0.5])
    quat = p.getQuaternionFromEuler([0.0, 0.0, 0.5])
    body = p.loadURDF(str(urdf_path()), [0.2, -0.45, 0.1], quat, useFixedBase=True, physicsClientId=bullet)
    links = {p.getJointInfo(body, i, physicsClientId=bullet)[12].decode(): i
             for i in range(p.getNumJoints(body, physicsClientId=bullet))}
    revolute = [i for i in range(p.getNumJoints(body, physicsClientId=bullet))
                if p.getJointInfo(body, i, physicsClientId=bullet)[2] == p.JOINT_REVOLUTE]
    assert len(revolute) == 7
    model = RobotModel(base)
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(100):
        q = model.random_configuration(rng)
        for j, v in zip(revolute, q, strict=True):
            p.resetJointState(body, j, v, physicsClientId=bullet)
        model.update(q)
        for frame in TOOL_FRAMES:
            state = p.getLinkState(body, links[frame], computeForwardKinematics=True, physicsClientId=bullet)
            pos_bullet = np.array(state[4])
            rot_bullet = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
            pose = model.frame_pose(frame)
            worst = max(worst, float(np.abs(pose[:3, 3] - pos_bullet).max()))
            np.testing.assert_allclose(pose[:3, 3], pos_bullet, atol=1e-6)
            np.testing.assert_allclose(pose[:3, :3], rot_bullet, atol=1e-6)
    assert worst < 1e-6


def test_pybullet_reads_the_same_limits(bullet):
    body = p.loadURDF(str(urdf_path()), useFixedBase=True, physicsClientId=bullet)
    lim = RobotModel().limits
    revolute = [p.getJointInfo(body, i, physicsClientId=bullet) for i in range(p.getNumJoints(body,
                                                                                               physicsClientId=bullet))]
    revolute = [info for info in revolute if info[2] == p.JOINT_REVOLUTE]
    np.testing.assert_allclose([info[8] for info in revolute], lim.q_min, atol=1e-9)
    np.testing.assert_allclose([info[9] for info in revolute], lim.q_max, atol=1e-9)
    np.testing.assert_allclose([info[10] for info in revolute], lim.tau_max)
    np.testing.assert_allclose([info[11] for info in revolute], lim.qd_max, atol=1e-9)


def test_unknown_frame_is_a_clear_error():
    with pytest.raises(KeyError, match="no frame 'nope'"):
        RobotModel().frame_id("nope")
