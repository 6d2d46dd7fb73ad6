"""``dpaftg verify-shield`` and the kit behind it: it passes on a sound cell, and on planted defects (a wrong
braking bound, a missing row, a sign error in a user's limit) it fails naming the property and the limit, with
a counterexample file that replays to the same failure. Case counts are small: the 10,000-case runs are a
command to run (docs/safety-testing.md), not a test."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shield_example

from dpaftg_ctrl.cli import main
from dpaftg_ctrl.config import ConfigError, parse_cell_config
from dpaftg_ctrl.safety.filter import FilterResult, FilterState
from dpaftg_ctrl.safety.limits import ArmDistance, JointPositionLimit, JointVelocityLimit, barrier_rate
from dpaftg_ctrl.safety.rows import Rows
from dpaftg_ctrl.safety.testing import ShieldCheckError, ShieldKit, assert_result_safe, replay, runner, verify
from dpaftg_ctrl.safety.testing.counterexample import (
    Counterexample,
    decode,
    encode,
    make_wrench,
    write_counterexample,
)
from dpaftg_ctrl.safety.testing.report import report_data
from dpaftg_ctrl.safety.testing.rollouts import ArmDistanceRollouts
from dpaftg_ctrl.safety.testing.sampling import NumpySource

SIM = Path("configs/cells/sim_pair.yaml")


@pytest.fixture(scope="module")
def example(tmp_path_factory: pytest.TempPathFactory):
    """The worked example's package, importable and registered (as if pip-installed)."""
    paths = shield_example.install(tmp_path_factory.mktemp("entry_points"))
    yield paths
    for p in paths:
        sys.path.remove(p)


def _stable(report) -> dict:
    data = report_data(report)
    data.pop("elapsed_s")
    for p in data["properties"]:
        p.pop("elapsed_s")
    return data


def test_a_sound_cell_passes_every_property_with_a_report(tmp_path: Path) -> None:
    out = tmp_path / "report"
    assert main(["verify-shield", "--cell", str(SIM), "--cases", "8", "--seed", "1", "--report", str(out),
                 "--no-progress"]) == 0
    data = json.loads((out / "report.json").read_text())
    assert data["passed"] and data["cases"] == 8
    names = {p["name"] for p in data["properties"]}
    assert {"hard_rows", "feasible_unchanged", "fallback_brakes", "zero_stays_zero", "faults_brake",
            "joint_limit_rollouts", "workspace_rollouts", "arm_distance_rollouts", "contact_rollouts"} <= names
    assert all(p["cases"] == 8 for p in data["properties"])
    assert "joint_position[chisel_arm]" in data["properties"][0]["margins"]  # worst margin per limit
    text = (out / "report.md").read_text()
    assert "PASSED" in text and "Worst margin per limit" in text
    assert not (out / "counterexamples").exists()


def test_the_same_seed_draws_the_same_cases_for_any_number_of_processes(monkeypatch) -> None:
    monkeypatch.setattr(runner, "CHUNK", 4)  # several chunks per process even for a few cases
    kit = ShieldKit.from_path(SIM)
    only = ["hard_rows", "joint_limit_rollouts"]
    first = _stable(verify(kit, 12, seed=7, only=only))
    assert _stable(verify(ShieldKit.from_path(SIM), 12, seed=7, only=only)) == first
    assert _stable(verify(kit, 12, seed=7, only=only, jobs=2)) == first
    assert _stable(verify(kit, 12, seed=8, only=only)) != first


def _continuous_bound(self: JointPositionLimit, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """A planted defect: the continuous braking bound sqrt(2 a d), which overshoots (docs/safety.md)."""
    up = np.sqrt(2 * self.accel * np.maximum(self.upper - q, 0.0))
    down = np.sqrt(2 * self.accel * np.maximum(q - self.lower, 0.0))
    return -down, up


def _failure_replays(prop, tmp_path: Path) -> dict:
    """The failure names a counterexample file that replays to the same failure; returns the failure."""
    assert not prop.passed and prop.failure is not None
    ce, outcome = replay(prop.failure["counterexample"])
    assert ce.property == prop.name and ce.limit == prop.failure["limit"]
    assert outcome.failure is not None
    assert (outcome.failure.limit, outcome.failure.message) == (ce.limit, ce.message)
    return prop.failure


def test_a_wrong_braking_bound_fails_naming_the_position_rows(monkeypatch, tmp_path: Path) -> None:
    monkeypatch.setattr(JointPositionLimit, "bounds", _continuous_bound)
    report = verify(ShieldKit.from_path(SIM), 300, report_dir=tmp_path, only=["hard_rows"])
    failure = _failure_replays(report.properties[0], tmp_path)
    assert failure["limit"].startswith("joint_position[")
    assert "braking bound" in failure["message"]


def test_a_missing_velocity_row_fails_naming_the_row(monkeypatch, tmp_path: Path) -> None:
    built = JointVelocityLimit.__init__

    def without_joint_7(self, *args, **kwargs) -> None:
        built(self, *args, **kwargs)
        self.hi = self.hi.copy()
        self.lo = self.lo.copy()
        self.hi[6], self.lo[6] = 1e20, -1e20  # the row is there in shape, but bounds nothing

    monkeypatch.setattr(JointVelocityLimit, "__init__", without_joint_7)
    report = verify(ShieldKit.from_path(SIM), 300, report_dir=tmp_path, only=["hard_rows"])
    failure = _failure_replays(report.properties[0], tmp_path)
    assert failure["limit"].startswith("joint_velocity[")
    assert "row 6 " in failure["message"] and "joint 7" in failure["message"]


def _flipped(rows_of):
    def rows(self, ctx) -> Rows:  # a planted sign error: the row's normal points into the box
        r = rows_of(self, ctx)
        return Rows(r.name, r.columns, r.lo, r.hi, soft=True, A=-r.A)

    return rows


def test_a_sign_error_in_a_user_limit_fails_its_declared_property(example, monkeypatch, tmp_path: Path) -> None:
    from clamp_keepout.limit import KeepOutBox

    kit = ShieldKit.from_path(shield_example.CELL)
    assert verify(kit, 10, only=["keep_out[chisel_arm]:approach"]).passed  # sound, it holds
    monkeypatch.setattr(KeepOutBox, "rows", _flipped(KeepOutBox.rows))
    report = verify(ShieldKit.from_path(shield_example.CELL), 50, report_dir=tmp_path,
                    only=["keep_out[chisel_arm]:approach"])
    failure = _failure_replays(report.properties[0], tmp_path)
    assert failure["limit"] == "keep_out[chisel_arm]"
    assert "inside what keep_out[chisel_arm] keeps it out of" in failure["message"]


LAB = Path("configs/cells/lab_iiwa_pair.yaml")


def _distance_case(kit: ShieldKit, index: int, seed: int = 0) -> tuple[ArmDistanceRollouts, dict]:
    prop = ArmDistanceRollouts()
    return prop, prop.draw(kit, NumpySource(runner.case_rng(seed, prop.name, index)))


@pytest.mark.parametrize("index", [632, 425])
def test_the_arms_stay_apart_in_the_lab_cells_old_counterexamples(index: int) -> None:
    """Seed 0 of the lab cell. Case 632: three capsule pairs closing at once; with rows for only the two
    nearest, the third (the wrists) closed 6 mm in one tick and ended 5.66 mm inside min_arm_distance at tick
    14. Case 425: nearly parallel wrists whose far ends closed at 0.56 m/s while their closest points closed at
    0.07 m/s; with a row at the closest points only, 3.1 mm inside. Both now stay outside (docs/safety.md)."""
    kit = ShieldKit.from_path(LAB)
    prop, case = _distance_case(kit, index)
    outcome = prop.check(kit, case)
    assert outcome.failure is None and not outcome.vacuous
    assert outcome.margins["arm_distance[chisel_arm,gripper_arm]"] >= 0.0


def _only_nearest_two(rows_of):
    def rows(self: ArmDistance, ctx) -> Rows:  # the rule of before: the two nearest pairs' closest points only
        r = rows_of(self, ctx)
        off = np.ones(self.count, dtype=bool)
        off[np.argsort(self.last_gaps[: self.count // 2])[:2]] = False
        return Rows(r.name, r.columns, np.where(off, -1e20, r.lo), r.hi, soft=True, A=np.where(off[:, None], 0.0, r.A))

    return rows


def test_distance_rows_for_the_nearest_two_pairs_only_fail_naming_the_distance_limit(monkeypatch,
                                                                                      tmp_path: Path) -> None:
    """A planted missing row (the old ``distance_rows: 2``): the lab cell's case 632 fails again, exactly as
    it did, and its counterexample file replays to the same failure."""
    monkeypatch.setattr(ArmDistance, "rows", _only_nearest_two(ArmDistance.rows))
    kit = ShieldKit.from_path(LAB)
    prop, case = _distance_case(kit, 632)
    outcome = prop.check(kit, case)
    assert outcome.failure is not None and outcome.failure.limit == "arm_distance[chisel_arm,gripper_arm]"
    assert outcome.failure.message.startswith("tick 14: the arms' capsules are 114.34 mm apart, 5.66 mm inside")
    path = tmp_path / "ce.json"
    write_counterexample(path, Counterexample(prop.name, outcome.failure.limit, outcome.failure.message, 0, 632,
                                              kit.path, kit.text, case))
    ce, again = replay(path)
    assert again.failure is not None and (again.failure.limit, again.failure.message) == (ce.limit, ce.message)


def _first_order_only(self: ArmDistance, gap, decel, dt):
    """A planted wrong braking bound: the first-order barrier g h alone, whatever the acceleration limit."""
    self._dt, self._gain, self._step = dt, barrier_rate(self.rate, dt), self.accel * dt * (1.0 + self.relax)
    return self._gain * gap


def test_a_first_order_distance_bound_fails_where_the_arms_cannot_brake_that_fast(monkeypatch,
                                                                                  tmp_path: Path) -> None:
    """With a low acceleration limit and a fast barrier (2 rad/s^2, distance_rate 100 /s: a cell the loader
    accepts) the barrier alone lets the arms approach faster than they can stop; the braking-aware row holds."""
    text = LAB.read_text().replace("  acceleration_limit: 5.0\n", "  acceleration_limit: 2.0\n  distance_rate: 100.0\n")
    cell = tmp_path / "fast_barrier.yaml"
    cell.write_text(text)
    only = ["arm_distance_rollouts"]
    assert verify(ShieldKit.from_path(cell), 3, only=only).passed
    monkeypatch.setattr(ArmDistance, "bound", _first_order_only)
    report = verify(ShieldKit.from_path(cell), 3, report_dir=tmp_path, only=only)
    failure = _failure_replays(report.properties[0], tmp_path)
    assert failure["limit"] == "arm_distance[chisel_arm,gripper_arm]" and failure["index"] == 0
    assert "inside min_arm_distance" in failure["message"]


def test_the_command_fails_on_a_planted_defect_and_replays_it(tmp_path: Path) -> None:
    """In a fresh process, through the entry point: exit 1 naming property, limit and counterexample."""
    (tmp_path / "broken_keepout.py").write_text(
        "from clamp_keepout.limit import KeepOutBox\n"
        "from dpaftg_ctrl.safety.rows import Rows\n\n\n"
        "class BrokenKeepOut(KeepOutBox):\n"
        "    def rows(self, ctx):\n"
        "        r = super().rows(ctx)\n"
        "        return Rows(r.name, r.columns, r.lo, r.hi, soft=True, A=-r.A)\n")
    shield_example.register(tmp_path, "broken_keepout", {"keep_out_box_broken": "broken_keepout:BrokenKeepOut"})
    added = shield_example.install(tmp_path / "ep")
    try:
        cell = tmp_path / "cell.yaml"
        text = shield_example.CELL.read_text()
        cell.write_text(text.replace("type: keep_out_box ", "type: keep_out_box_broken "))
        env = shield_example.env([str(tmp_path), str(tmp_path / "ep"), str(shield_example.EXAMPLE)])
        run = subprocess.run([sys.executable, "-m", "dpaftg_ctrl", "verify-shield", "--cell", str(cell), "--cases",
                              "40", "--only", "keep_out[chisel_arm]:approach", "--report", str(tmp_path / "r"),
                              "--no-progress"], env=env, capture_output=True, text=True, timeout=600, check=False)
        assert run.returncode == 1, run.stderr
        assert "FAILED keep_out[chisel_arm]:approach: limit keep_out[chisel_arm]" in run.stderr
        path = next((tmp_path / "r" / "counterexamples").glob("*.json"))
        assert str(path) in run.stderr
        again = subprocess.run([sys.executable, "-m", "dpaftg_ctrl", "verify-shield", "--replay", str(path)], env=env,
                               capture_output=True, text=True, timeout=300, check=False)
        assert again.returncode == 1 and "the same failure" in again.stdout, again.stdout + again.stderr
    finally:
        for p in added:
            sys.path.remove(p)


def test_a_violated_row_is_told_in_words() -> None:
    kit = ShieldKit.from_path(SIM)
    zero = {n: np.zeros(7) for n in kit.robot_names}
    state = FilterState(0.0, dict(kit.home), zero)
    command = {n: np.zeros(7) for n in kit.robot_names}
    command["chisel_arm"][3] = kit.joints["chisel_arm"].vmax[3] + 0.01  # too fast, and a step beyond a dt
    result = FilterResult(command, True, (), None, False, 0.0)
    with pytest.raises(ShieldCheckError) as info:
        assert_result_safe(kit, state, result)
    text = str(info.value)
    assert "joint_velocity[chisel_arm] row 3 (chisel_arm joint 4" in text and "above the velocity limit" in text
    assert "joint_acceleration[chisel_arm] row 3" in text
    assert {v.limit for v in info.value.violations} >= {"joint_velocity[chisel_arm]", "joint_acceleration[chisel_arm]"}


def test_a_counterexample_case_round_trips_exactly() -> None:
    state = FilterState(np.nan, {"a": np.array([0.1, np.inf, -1e-300])}, {"a": np.zeros(3)},
                        {"s": make_wrench(1.0, [np.nan, 2.0, 3.0], np.zeros(3))})
    case = decode(json.loads(json.dumps(encode({"state": state, "kind": "q_nan", "n": 3}))))
    back = case["state"]
    assert np.isnan(back.stamp) and np.array_equal(back.q["a"], state.q["a"])
    assert np.isnan(back.wrenches["s"].force[0]) and back.wrenches["s"].force[2] == 3.0
    assert case["kind"] == "q_nan" and case["n"] == 3


def test_user_limits_in_a_cell_file_are_validated_at_load(example) -> None:
    text = shield_example.CELL.read_text()
    assert parse_cell_config(text, "cell.yaml").safety.limits[0].type == "keep_out_box"
    for edit, key, reason in [
            (("type: keep_out_box ", "type: no_such_limit "), "safety.limits[0].type", "no limit type 'no_such_limit'"),
            (("robot: chisel_arm\n      min", "robot: elbow_arm\n      min"), "safety.limits[0].robot",
             "no robot named 'elbow_arm'"),
            (("clearance: 0.02", "clearance: 5.0"), "safety.limits[0].clearance", "less than or equal"),
            (("clearance: 0.02", "clearence: 0.02"), "safety.limits[0].clearence", "unknown key"),
            (("max: [0.70, -0.26, 0.15]", "max: [0.50, -0.26, 0.15]"), "safety.limits[0]", "must be below")]:
        with pytest.raises(ConfigError) as info:
            parse_cell_config(text.replace(*edit), "cell.yaml")
        line = str(info.value).splitlines()[0]
        assert line.startswith("cell.yaml:") and key in line and reason in line, line
