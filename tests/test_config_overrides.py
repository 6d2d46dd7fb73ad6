"""``--set key.path=value``: overrides of a cell or policy file, validated like the file, faults naming them."""

from __future__ import annotations

from pathlib import Path

import pytest

from dpaftg_ctrl.config import ConfigError, load_cell_config
from dpaftg_ctrl.config.overrides import parse_override

ROOT = Path(__file__).resolve().parents[1]
CELL = ROOT / "configs/cells/sim_pair.yaml"


def _faults(overrides: list[str]) -> list[str]:
    with pytest.raises(ConfigError) as exc:
        load_cell_config(CELL, overrides=overrides)
    return [str(f) for f in exc.value.faults]


def test_an_override_replaces_or_adds_a_value():
    cfg = load_cell_config(CELL, overrides=["safety.force_limit=30", "robots.gripper_arm.initial_q=[0, 0.6, 0, "
                                            "-1.3, 0, 1.1, 0]", "robots[0].initial_q[1]=0.65",
                                            "safety.stale_camera_s=0.4"])
    assert cfg.safety.force_limit == 30.0
    assert cfg.robots[1].initial_q == (0.0, 0.6, 0.0, -1.3, 0.0, 1.1, 0.0)
    assert cfg.robots[0].initial_q[1] == 0.65
    assert cfg.safety.stale_camera_s == 0.4  # not in the file: added
    base = load_cell_config(CELL)
    assert base.safety.force_limit == 35.0  # the file itself is unchanged


def test_a_later_override_wins():
    cfg = load_cell_config(CELL, overrides=["safety.force_limit=30", "safety.force_limit=32"])
    assert cfg.safety.force_limit == 32.0


def test_a_bad_value_names_the_override_not_the_file():
    faults = _faults(["safety.acceleration_limit=abc"])
    assert faults and all(f.startswith("--set safety.acceleration_limit=abc: safety.acceleration_limit: ")
                          for f in faults)
    assert "valid number" in faults[0] and "'abc'" in faults[0]


def test_the_semantic_checks_see_overridden_values():
    (fault,) = _faults(["robots.chisel_arm.initial_q.2=9"])
    assert fault.startswith("--set robots.chisel_arm.initial_q.2=9: robots[0].initial_q[2]: 9.0 rad outside")
    (fault,) = _faults(["safety.force_limit=70"])  # a cross-field check of the section holding the override
    assert fault.startswith(f"{CELL}:") and "force_limit (70.0 N)" in fault
    assert fault.endswith("(with --set safety.force_limit=70)")


@pytest.mark.parametrize(("item", "reason"), [
    ("nosuch=1", "nosuch: unknown key"),
    ("simulation.gui=yes", "YAML 1.1 boolean"),
    ("robots[5].model=iiwa7", "index 5 beyond the 2 items"),
    ("robots.left_arm.model=iiwa7", "no item named 'left_arm'"),
    ("name.first=x", "below a str value"),
    ("safety.force_limit", "expected KEY.PATH=VALUE"),
    ("=3", "expected KEY.PATH=VALUE"),
    ("safety..force_limit=3", "expected KEY.PATH=VALUE"),
    ("safety.force_limit=[1, *a]", "alias *a refused"),
])
def test_malformed_or_misdirected_overrides_are_refused_with_their_text(item, reason):
    faults = _faults([item])
    assert faults[0].startswith(f"--set {item}: "), faults
    assert reason in faults[0], faults


def test_every_fault_is_reported_at_once():
    faults = _faults(["nosuch=1", "safety.force_limit=abc"])
    assert len(faults) == 2 and {f.split(":")[0] for f in faults} == {"--set nosuch=1", "--set safety.force_limit=abc"}


def test_key_syntax():
    assert parse_override("robots[0].initial_q.2=1").keys == ("robots", "0", "initial_q", "2")
    assert parse_override("a.b-c=x=y").value == "x=y"


def test_policy_configs_take_overrides_too():
    pytest.importorskip("torch", reason="the 'learning' extra is not installed")
    from dpaftg_ctrl.policies.baselines.config import load_baseline_config
    from dpaftg_ctrl.policies.config import load_policy_config

    cfg = load_policy_config(ROOT / "configs/policies/dpaftg.yaml", ["vqvae.codebook_size=8", "vqvae.train.epochs=2"])
    assert cfg.vqvae.codebook_size == 8 and cfg.vqvae.train.epochs == 2
    with pytest.raises(ConfigError, match=r"ddim_steps \(500\) exceeds .* \(with --set planner\.ddim_steps=500\)"):
        load_policy_config(ROOT / "configs/policies/dpaftg.yaml", ["planner.ddim_steps=500"])
    with pytest.raises(ConfigError, match=r"^--set vqvae\.codebook_size=1: vqvae\.codebook_size: "):
        load_policy_config(ROOT / "configs/policies/dpaftg.yaml", ["vqvae.codebook_size=1"])
    bc = load_baseline_config(ROOT / "configs/policies/bc.yaml", ["train.epochs=3"])
    assert bc.train.epochs == 3


BAD = "safety.acceleration_limit=abc"


@pytest.mark.parametrize("argv", [
    ["check-config", str(CELL)],
    ["sim", "--cell", str(CELL), "--out", "{tmp}/sim"],
    ["collect", "--cell", str(CELL), "--out", "{tmp}/demos", "--shapes", "square"],
    ["eval", "--cell", str(CELL), "--protocol", str(ROOT / "configs/eval/paper.yaml"), "--out", "{tmp}/eval"],
    ["check-hw", "--cell", str(CELL)],
])
def test_commands_refuse_a_bad_override_naming_it(argv, tmp_path, capsys):
    from dpaftg_ctrl.cli import main

    rc = main([a.replace("{tmp}", str(tmp_path)) for a in argv] + ["--set", BAD])
    assert rc == 2
    err = capsys.readouterr().err
    assert f"--set {BAD}: safety.acceleration_limit: Input should be a valid number" in err
    assert not [f for f in tmp_path.rglob("*.json") if f.name in ("results.json", "attrs.json")]  # nothing ran


@pytest.mark.parametrize("command", ["run", "planner-node", "control-node"])
def test_runtime_commands_refuse_a_bad_override_naming_it(command, capsys):
    from dpaftg_ctrl.cli import main

    assert main([command, "--cell", str(CELL), "--policy", "expert", "--set", BAD]) == 2  # bad input: exit 2
    assert f"--set {BAD}: safety.acceleration_limit: " in capsys.readouterr().err


def test_check_config_reports_the_overridden_values(capsys):
    from dpaftg_ctrl.cli import main

    assert main(["check-config", str(CELL), "--set", "rates.planner_hz=10"]) == 0
    assert "planner 10 Hz" in capsys.readouterr().out


def test_eval_sessions_get_the_overrides(tmp_path):
    from dpaftg_ctrl.evaluation.protocol import load_protocol
    from dpaftg_ctrl.evaluation.runner import EvalRunner

    runner = EvalRunner(load_protocol(ROOT / "configs/eval/paper.yaml"), CELL, tmp_path, quick=True,
                        overrides=["safety.force_limit=30"])
    import pickle

    assert pickle.loads(pickle.dumps(runner)).overrides == ("safety.force_limit=30",)  # reaches --jobs workers
    with pytest.raises(ConfigError, match="force_limit"):
        EvalRunner(load_protocol(ROOT / "configs/eval/paper.yaml"), CELL, tmp_path, quick=True,
                   overrides=["safety.force_limit=0"]).preflight()
