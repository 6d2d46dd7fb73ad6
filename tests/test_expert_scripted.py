"""The scripted expert: the two-rate protocol, per-episode strategies, the first phases in the simulated cell."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from dpaftg_ctrl.config import load_cell_config
from dpaftg_ctrl.policy_registry import policy_factory

ROOT = Path(__file__).resolve().parents[1]
CELL = ROOT / "configs/cells/sim_pair.yaml"


@dataclass
class _State:  # test-only stand-ins for the shield: the expert, not the filter, is under test here
    stamp: float
    q: dict
    qd_prev: dict
    wrenches: dict


@dataclass
class _Result:
    command: dict
    modified: bool = False
    active: tuple = ()
    event: object = None


class _ClipFilter:
    state_type = _State

    def __init__(self, limits: dict) -> None:
        self.limits = limits

    def filter(self, state, nominal):
        return _Result({k: np.clip(v, -self.limits[k], self.limits[k]) for k, v in nominal.items()})

    def brake(self, state):
        return _Result({k: np.zeros(len(v)) for k, v in state.q.items()})

    def reset(self):
        pass


class _NoMonitor:
    def check(self, obs, command):
        return []

    def reset(self):
        pass


def test_registry_builds_the_expert_with_its_protocol():
    cfg = load_cell_config(CELL)
    expert = policy_factory("expert")(cfg, None)
    assert expert.requirements.needs_context
    assert expert.phase_names == ["approach", "chiseling", "gripper_approach", "chisel_and_peel", "separation"]
    assert not policy_factory("expert")(cfg, None, force_reaction=False).strategy.force_reaction
    with pytest.raises(ValueError, match="no checkpoint"):
        policy_factory("expert")(cfg, Path("/nonexistent"))


def test_strategies_are_drawn_per_episode_and_repeat_with_the_seed():
    expert = policy_factory("expert")(load_cell_config(CELL), None)
    seen = []
    for seed in range(16):
        expert.reset(seed)
        seen.append(expert.strategy)
    assert {s.primitive for s in seen} == {"oscillate_forward", "lever_pry"}
    assert {s.direction for s in seen} == {-1, 1} and {s.corner for s in seen} == {"pivot", "sweep"}
    assert len({round(s.attack_deg, 3) for s in seen}) > 10
    assert all(s.osc_hz >= 10.0 for s in seen)  # the paper's >= 10 Hz chiseling
    expert.reset(3)
    again = expert.strategy
    expert.reset(3)
    assert expert.strategy == again


def test_expert_approaches_and_chisels_under_the_edge():
    from dpaftg_ctrl.runtime.session import SimSession

    session = SimSession(CELL, "expert", "square")
    limits = {n: r.velocity_limits * 0.8 for n, r in session.cell.robots.items()}
    session.shield = (_ClipFilter(limits), _NoMonitor())
    try:
        out = session.run(seed=1, max_duration=4.0)
    finally:
        session.close()
    rec = out.record
    assert not out.result.aborted
    phases = set(rec.phase.tolist())
    assert {0, 1} <= phases  # approach, then chiseling
    norms = np.linalg.norm(rec.force, axis=1)
    chiseling = norms[rec.phase == 1]
    assert chiseling.max() > 2.0  # the chisel works against the substrate and the sheet edge ...
    assert chiseling.max() < 40.0  # ... under force regulation
    assert np.all(np.isfinite(rec.force))


def test_glide_point_is_a_smoothstep_with_its_own_velocity():
    from dpaftg_ctrl.policies.expert.glide import glide_point

    start, goal, duration = np.array([0.1, 0.2, 0.0]), np.array([0.1, 0.16, 0.004]), 0.6
    p0, v0 = glide_point(start, goal, 0.0, duration)
    p1, v1 = glide_point(start, goal, 1.0, duration)
    np.testing.assert_allclose(p0, start)
    np.testing.assert_allclose(p1, goal)
    assert np.allclose(v0, 0.0) and np.allclose(v1, 0.0)  # no velocity step at either end
    us = np.linspace(0.0, 1.0, 601)
    pts = np.array([glide_point(start, goal, u, duration)[0] for u in us])
    vel = np.array([glide_point(start, goal, u, duration)[1] for u in us])
    numeric = np.gradient(pts, us * duration, axis=0)
    np.testing.assert_allclose(vel[5:-5], numeric[5:-5], atol=1e-4)  # the feed-forward is the path's rate
    mean_speed = np.linalg.norm(goal - start) / duration
    assert np.isclose(np.linalg.norm(vel, axis=1).max(), 1.5 * mean_speed, rtol=1e-3)
    np.testing.assert_allclose(glide_point(start, goal, 1.7, duration)[0], goal)  # clamped past the end


def _logged_run(options: dict, seed: int, duration: float, record) -> list:
    """One expert episode on the square; ``record(expert, action, obs)`` is kept for every tick. It must not
    abort."""
    from dpaftg_ctrl.runtime.session import SimSession

    session = SimSession(CELL, "expert", "square", options)
    expert = session.policy
    act = expert.act
    log: list = []

    def logged(plan, obs):
        out = act(plan, obs)
        log.append(record(expert, out, obs))
        return out

    expert.act = logged
    try:
        out = session.run(seed=seed, max_duration=duration)
    finally:
        session.close()
    assert not out.result.aborted
    return log


def test_the_blade_glides_between_edges():
    """Between two edges the chisel tip moves on a smooth path at a bounded speed over the whole move (not a
    0.2 s jump at the position gain's cap), so the skill spans several planner windows."""
    def record(expert, out, obs):
        q = obs.joints[expert.chisel_arm].q
        return (expert.moving > 0 and expert.retract_t <= 0, expert.ctl[expert.chisel_arm].pose(q)[:3, 3].copy())

    log = _logged_run({}, 1, 9.0, record)
    gliding = np.array([g for g, _ in log])
    tip = np.array([p for _, p in log])
    speed = np.linalg.norm(np.diff(tip, axis=0), axis=1) * 60.0
    starts = np.flatnonzero(np.diff(gliding.astype(int)) == 1) + 1
    ends = np.flatnonzero(np.diff(gliding.astype(int)) == -1) + 1
    assert len(starts) >= 1 and len(ends) >= 1  # the expert moved on from its first edge
    a, b = starts[0], ends[ends > starts[0]][0]
    travel = np.linalg.norm(tip[b] - tip[a])
    assert travel > 0.02  # a real move to the next edge ...
    assert b - a >= 24  # ... over at least two planner windows
    assert speed[a:b].max() < 0.16  # GLIDE_SPEED's 1.5x peak and the tracking lag, not the 0.2 m/s cap


def test_glide_rotation_turns_about_one_axis_along_the_smoothstep():
    import pinocchio as pin

    from dpaftg_ctrl.policies.expert.glide import glide_rotation

    start = pin.exp3(np.array([0.1, -0.4, 1.2]))
    goal = pin.exp3(np.array([0.0, 0.3, -0.2]))
    duration = 1.5
    r0, w0 = glide_rotation(start, goal, 0.0, duration)
    r1, w1 = glide_rotation(start, goal, 1.0, duration)
    np.testing.assert_allclose(r0, start, atol=1e-12)
    np.testing.assert_allclose(r1, goal, atol=1e-9)
    assert np.allclose(w0, 0.0) and np.allclose(w1, 0.0)  # no angular velocity step at either end
    dt = 1e-5
    for u in (0.2, 0.5, 0.8):
        ra, w = glide_rotation(start, goal, u, duration)
        rb, _ = glide_rotation(start, goal, u + dt / duration, duration)
        np.testing.assert_allclose(pin.log3(rb @ ra.T) / dt, w, atol=1e-4)  # the feed-forward is the path's rate
    axis = pin.log3(goal @ start.T)
    mean_rate = np.linalg.norm(axis) / duration
    assert np.isclose(np.linalg.norm(glide_rotation(start, goal, 0.5, duration)[1]), 1.5 * mean_rate)


@pytest.mark.parametrize("approach", ["glide", "pull"])
def test_the_glide_approach_reaches_the_first_edge_at_bounded_joint_rates(approach):
    """With ``approach: glide`` the chisel turns and travels from home to its first edge along one smooth move
    at bounded joint rates, where the default ``pull`` (the pose gains alone) peaks near 1.9 rad/s a joint; both
    arrive with the blade level, no roll about the shaft."""
    def record(expert, out, obs):
        q = obs.joints[expert.chisel_arm].q
        return (expert.phase, out.joint_velocities[expert.chisel_arm].copy(), expert.ctl[expert.chisel_arm].pose(q))

    log = _logged_run({"approach": approach}, 2, 5.0, record)
    phases = np.array([p for p, _, _ in log])
    approaching = phases == 0
    assert approaching.any() and (phases == 1).any()  # it reached the edge and began chiseling
    peak = np.abs(np.array([v for _, v, _ in log])[approaching]).max()
    assert peak < 1.2 if approach == "glide" else peak > 1.5
    pose = log[int(np.flatnonzero(phases == 1)[0])][2]
    shaft, up = pose[:3, 2], pose[:3, 0]
    side = np.cross([0.0, 0.0, 1.0], shaft)
    roll = np.degrees(np.arcsin(np.dot(up, side / np.linalg.norm(side))))
    assert abs(roll) < 1.0


def test_an_unknown_approach_is_refused():
    from dpaftg_ctrl.policies.expert.strategy import sample_strategy

    with pytest.raises(ValueError, match="approach"):
        sample_strategy(np.random.default_rng(0), approach="teleport")


def test_an_option_given_as_a_range_is_drawn_per_episode_and_leaves_the_rest_of_the_draw():
    from dpaftg_ctrl.policies.expert.strategy import sample_strategy

    plain = [sample_strategy(np.random.default_rng(seed)) for seed in range(8)]
    ranged = [sample_strategy(np.random.default_rng(seed), standoff=[0.012, 0.03]) for seed in range(8)]
    standoffs = [s.standoff for s in ranged]
    assert all(0.012 <= x <= 0.03 for x in standoffs) and len(set(standoffs)) == 8
    for a, b in zip(plain, ranged, strict=True):
        assert {**a.to_dict(), "standoff": None} == {**b.to_dict(), "standoff": None}
    for bad in ([0.03, 0.012], [0.01], ["a", "b"]):
        with pytest.raises(ValueError, match="standoff: a range"):
            sample_strategy(np.random.default_rng(0), standoff=bad)


@pytest.mark.parametrize("entry_speed", [None, 0.025])
def test_the_entry_under_the_edge_runs_at_its_own_speed(entry_speed):
    """``entry_speed`` sets the advance from outside the edge into the stroke band (0.6 of ``insert_depth``);
    in the band the blade goes on at ``insert_speed``. None (the default) enters at ``insert_speed``."""
    def record(expert, out, obs):
        return expert.phase, expert.flap, expert.depth, expert.strategy

    options = {"approach": "glide"} if entry_speed is None else {"approach": "glide", "entry_speed": entry_speed}
    log = _logged_run(options, 2, 6.0, record)
    strategy = log[0][3]
    chiseling = [(f, d) for p, f, d, _ in log if p == 1]
    first = chiseling[0][0]
    depth = np.array([d for f, d in chiseling if f == first])  # the first edge, until the blade moves on
    steps = np.diff(depth) * 60.0
    entering = depth[:-1] < 0.6 * strategy.insert_depth
    assert entering.sum() > 30
    assert steps[entering].max() == pytest.approx(entry_speed or strategy.insert_speed, rel=1e-6)
    if (~entering).any():
        assert steps[~entering].max() <= strategy.insert_speed * (1 + 1e-6)


def test_an_entry_speed_out_of_range_is_refused():
    from dpaftg_ctrl.policies.expert.strategy import Strategy

    with pytest.raises(ValueError, match="entry_speed"):
        Strategy(entry_speed=0.0)


@pytest.mark.parametrize("standoff", [0.008, 0.02])
def test_the_approach_lands_at_the_standoff_outside_the_first_edge(standoff):
    """The chisel starts chiseling ``standoff`` outside its first edge and enters from there, in contact."""
    def record(expert, out, obs):
        return expert.phase, expert.flap, expert.depth

    log = _logged_run({"approach": "glide", "entry_speed": 0.025, "standoff": standoff}, 2, 5.0, record)
    chiseling = [(f, d) for p, f, d in log if p == 1]
    assert chiseling, "the approach never handed over to chiseling"
    first = chiseling[0][0]
    depth = np.array([d for f, d in chiseling if f == first])
    assert depth[0] == pytest.approx(-standoff, abs=0.025 / 60 + 1e-9)
    assert depth.max() > 0.0  # and goes under the edge


@pytest.mark.parametrize("standoff", [0.0, 0.002, 0.05])
def test_a_standoff_out_of_range_is_refused(standoff):
    from dpaftg_ctrl.policies.expert.strategy import Strategy

    with pytest.raises(ValueError, match="standoff"):
        Strategy(standoff=standoff)


def _landings(options: dict, seeds: range) -> list[tuple[np.ndarray, float]]:
    """The chisel tip where each episode's approach hands over to chiseling, and the standoff it landed at."""
    out = []
    for seed in seeds:
        def record(expert, action, obs):
            q = obs.joints[expert.chisel_arm].q
            return expert.phase, expert.ctl[expert.chisel_arm].pose(q)[:3, 3].copy(), expert.entry_standoff

        log = _logged_run(options, seed, 3.4, record)
        tip, standoff = next((p, s) for phase, p, s in log if phase == 1)
        out.append((tip, standoff))
    return out


def test_a_nominal_landing_is_one_pose_whatever_the_draw():
    """``landing: nominal`` measures the standoff from where the first edge lies under the sheet's undrawn
    pose: the blade lands at one depth along the heading on every draw (the entry is as long as the draw makes
    it); ``landing: edge`` lands ``standoff`` outside the drawn edge, so the landing follows the draw."""
    options = {"approach": "glide", "entry_speed": 0.025, "standoff": 0.02}
    nominal = _landings({**options, "landing": "nominal"}, range(4))
    edge = _landings(options, range(4))
    # the square's first edge faces the chisel arm (-y): the heading is +y, the landing's depth its y
    assert np.ptp([tip[1] for tip, _ in nominal]) < 0.003
    assert np.ptp([tip[1] for tip, _ in edge]) > 0.006
    assert all(s == 0.02 for _, s in edge)
    assert np.ptp([s for _, s in nominal]) > 0.006  # the entries differ in length instead


def test_the_entry_pause_holds_the_blade_still_at_the_landing():
    """``entry_pause`` holds the blade where it landed, without the stroke's oscillation, for that long on the
    first edge; then the entry advances at ``entry_speed``."""
    def record(expert, action, obs):
        return expert.phase, expert.depth, expert._entry_pausing()

    log = _logged_run({"approach": "glide", "entry_speed": 0.025, "standoff": 0.02, "entry_pause": 0.5}, 2, 4.6,
                      record)
    chiseling = [(d, p) for phase, d, p in log if phase == 1]
    depth = np.array([d for d, _ in chiseling])
    held = np.array([p for _, p in chiseling])
    assert 29 <= held.sum() <= 31 and held[: held.sum()].all()  # 0.5 s at 60 Hz, from the landing on
    assert np.ptp(depth[held]) == 0.0
    assert depth[held.sum() + 5] > depth[0]  # and then it advances


@pytest.mark.parametrize(("key", "value"), [("landing", "sheet"), ("entry_pause", -0.1), ("entry_pause", 3.0)])
def test_a_landing_or_entry_pause_out_of_range_is_refused(key, value):
    from dpaftg_ctrl.policies.expert.strategy import Strategy

    with pytest.raises(ValueError, match=key):
        Strategy(**{key: value})


def test_a_nominal_standoff_grows_with_the_draw_that_moves_the_edge_away():
    """The nominal landing stays where the undrawn edge would have it: a sheet drawn 5 mm further along the
    heading gives an entry 5 mm longer, one turned about its centre the landing's depth along the turned heading,
    one drawn past the landing ``MIN_STANDOFF`` outside its edge; without a substrate it is refused."""
    from dpaftg_ctrl.policies.expert.landing import MIN_STANDOFF, entry_standoff
    from dpaftg_ctrl.policies.expert.strategy import Strategy

    s = Strategy(landing="nominal", standoff=0.02)
    substrate = (0.5, 0.0)

    def ctx(dy: float, yaw: float = 0.0, scale: float = 1.0) -> tuple[dict, dict]:
        c, sn = np.cos(yaw), np.sin(yaw)
        centre = np.array([0.5, dy])
        edge = centre + scale * np.array([-sn * -0.08, c * -0.08])  # the edge 80 mm from the centre, toward -y
        return ({"yaw": yaw, "center": centre.tolist(), "scale": scale},
                {"edge_point": edge.tolist(), "normal": [sn, -c]})

    assert entry_standoff(s, *ctx(0.0), substrate) == pytest.approx(0.02)
    assert entry_standoff(s, *ctx(0.005), substrate) == pytest.approx(0.025)
    assert entry_standoff(s, *ctx(0.0, scale=0.95), substrate) == pytest.approx(0.024)  # 4 mm nearer
    assert entry_standoff(s, *ctx(0.0, yaw=0.05), substrate) == pytest.approx(0.1 * np.cos(0.05) - 0.08)
    assert entry_standoff(s, *ctx(-0.03), substrate) == MIN_STANDOFF
    assert entry_standoff(Strategy(standoff=0.02), *ctx(0.005), substrate) == 0.02  # "edge": the standoff as drawn
    with pytest.raises(ValueError, match="substrate"):
        entry_standoff(s, *ctx(0.0), None)
