"""The expert's chisel band and the calibration policies (open-loop replay, square prior), without physics."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from dpaftg_ctrl.config import load_cell_config
from dpaftg_ctrl.policies.expert import ScriptedExpert
from dpaftg_ctrl.policies.expert.calibration import ActionRecorder, OpenLoopReplay, SquarePriorExpert
from dpaftg_ctrl.types import Action, FastObservation, GripperCommand, JointState, SlowObservation

CELL = Path(__file__).resolve().parents[1] / "configs/cells/sim_pair.yaml"


def _square_context(half: float = 0.085, per_side: int = 4, centre: tuple[float, float] = (0.5, 0.0)) -> dict:
    """A square sheet's context as the sim world gives it: flaps CCW from the middle of the -y side."""
    flaps = []
    normals = [(0.0, -1.0), (1.0, 0.0), (0.0, 1.0), (-1.0, 0.0)]
    for side, (nx, ny) in enumerate(normals):
        tx, ty = -ny, nx  # CCW tangent
        for k in range(per_side):
            u = (k + 0.5) / per_side * 2 * half - half
            x = centre[0] + nx * half + tx * u
            y = centre[1] + ny * half + ty * u
            flaps.append({"edge_point": [x, y], "normal": [nx, ny], "magnet": [x - 0.008 * nx, y - 0.008 * ny],
                          "s": (side * per_side + k) / (4 * per_side), "lifted": False})
    shift = per_side // 2  # start the ring in the middle of the chisel-facing side
    flaps = flaps[-shift:] + flaps[:-shift] if shift else flaps
    poly = [[centre[0] - half, centre[1] - half], [centre[0] + half, centre[1] - half],
            [centre[0] + half, centre[1] + half], [centre[0] - half, centre[1] + half]]
    return {"shape": "square", "polygon": poly, "center": list(centre), "yaw": 0.0, "scale": 1.0,
            "surface_z": 0.1, "sheet_bottom_z": 0.1015, "sheet_thickness": 0.002, "flap_width": 0.025,
            "bond_count": len(flaps), "flaps": flaps, "sheet_lift": 0.0, "grasped": False, "time": 0.0}


def _slow(ctx: dict, stamp: float = 0.0) -> SlowObservation:
    return SlowObservation(stamp, {}, {}, {}, np.zeros(1), context=ctx)


@pytest.fixture(scope="module")
def cell():
    return load_cell_config(CELL)


def test_chisel_band_faces_the_chisel_arm_and_leaves_out_the_elbow_limit_edge(cell):
    expert = ScriptedExpert(cell)
    ctx = _square_context()
    expert.plan(_slow(ctx))
    seq = expert.sequence
    flaps = ctx["flaps"]
    assert seq[0] == expert.flap
    assert all(flaps[i]["normal"] == [0.0, -1.0] for i in seq)  # only the near side
    near_side = [i for i, f in enumerate(flaps) if f["normal"] == [0.0, -1.0]]
    left_end = min(near_side, key=lambda i: flaps[i]["edge_point"][0])
    assert left_end not in seq  # nearest the chisel arm's base: the elbow would fold into its limit
    assert len(seq) >= 2


def test_gripper_comes_in_only_after_the_band_is_free(cell):
    expert = ScriptedExpert(cell)
    ctx = _square_context()
    expert.plan(_slow(ctx))
    expert._set_phase(1)  # chiseling
    for i in expert.sequence[:-1]:
        ctx["flaps"][i]["lifted"] = True
    expert.plan(_slow(ctx, 0.2))
    assert expert.phase == 1
    ctx["flaps"][expert.sequence[-1]]["lifted"] = True
    expert.plan(_slow(ctx, 0.4))
    assert expert.phase == 2 and expert.clear
    assert expert.grasp_flap in expert.sequence


def _fast(t: float) -> FastObservation:
    q = np.zeros(7)
    joints = {"chisel_arm": JointState(t, q, q), "gripper_arm": JointState(t, q, q)}
    return FastObservation(t, joints, {}, {})


def test_open_loop_replay_returns_the_recording_then_holds_still():
    actions = [Action({"a": np.full(7, float(k))}, {"g": GripperCommand(0.01 * k, 40.0)}) for k in range(3)]
    replay = OpenLoopReplay(actions, [0, 1, 1])
    replay.reset(5)
    out = [replay.act(None, _fast(0.0)) for _ in range(5)]
    assert [float(a.joint_velocities["a"][0]) for a in out[:3]] == [0.0, 1.0, 2.0]
    assert np.all(out[4].joint_velocities["a"] == 0.0)
    assert out[4].gripper["g"].width == pytest.approx(0.02)
    assert replay.phase == 1
    with pytest.raises(ValueError, match="at least one action"):
        OpenLoopReplay([], [])


def test_recorder_keeps_copies_of_what_the_inner_policy_did(cell):
    expert = ScriptedExpert(cell)
    rec = ActionRecorder(expert)
    rec.reset(0)
    rec.plan(_slow(_square_context()))
    a = rec.act(None, _fast(0.0))
    assert len(rec.actions) == 1 and rec.phases == [expert.phase]
    assert rec.actions[0].joint_velocities["chisel_arm"] is not a.joint_velocities["chisel_arm"]


def test_square_prior_plans_on_the_square_geometry_with_the_real_lifted_flags(cell):
    square = _square_context()
    real = _square_context(half=0.06)
    for f in real["flaps"]:
        f["normal"] = [math.cos(1.0), math.sin(1.0)]
    real["flaps"][3]["lifted"] = True
    expert = SquarePriorExpert(cell, square)
    expert.plan(_slow(real))
    seen = expert.ctx["flaps"]
    assert [f["edge_point"] for f in seen] == [f["edge_point"] for f in square["flaps"]]
    assert [f["lifted"] for f in seen] == [f["lifted"] for f in real["flaps"]]
    with pytest.raises(ValueError, match="flaps"):
        SquarePriorExpert(cell, {"flaps": []})


def test_peel_turns_the_held_edge_about_the_far_side_of_the_sheet(cell):
    expert = ScriptedExpert(cell)
    ctx = _square_context()
    expert.plan(_slow(ctx))
    near = ctx["flaps"][expert.flap]
    edge, normal = np.array(near["edge_point"]), np.array(near["normal"])
    expert.peel_lever = expert._peel_lever(edge, normal)
    assert expert.peel_lever == pytest.approx(0.17 - 0.008)  # across the square to its far magnets
    path = np.array([expert._peel_target(edge, normal, 0.1, u) for u in np.linspace(0.0, 1.0, 11)])
    pivot = np.r_[edge - normal * (0.004 + expert.peel_lever), path[0, 2]]
    radius = np.linalg.norm(path - pivot, axis=1)
    assert np.allclose(radius, expert.peel_lever, atol=1e-9)  # an arc about the far side
    assert path[-1, 2] - path[0, 2] == pytest.approx(0.06)
    inward = (path[-1, :2] - path[0, :2]) @ -normal
    assert 0.0 < inward < 0.015  # not the 4 cm straight inward stroke that pushed the plate against its magnets
