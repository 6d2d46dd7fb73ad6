"""The four baselines under the two-rate protocol: train, save, load to identical outputs, refusals, shapes,
DP's open-loop chunk, RDP's 20 Hz force-conditioned decoding, BC's determinism; ``dpaftg train`` dispatch."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
from policy_toys import DOF, write_toy_store

from dpaftg_ctrl.cli import main
from dpaftg_ctrl.config.cell import load_cell_config
from dpaftg_ctrl.config.errors import ConfigError
from dpaftg_ctrl.policies.baselines.config import (
    BcConfig,
    DiffusionPolicyConfig,
    RdpConfig,
    load_baseline_config,
    parse_baseline_config,
)
from dpaftg_ctrl.policies.baselines.train import train_baseline
from dpaftg_ctrl.policies.checkpoint import CheckpointError
from dpaftg_ctrl.policy import Plan
from dpaftg_ctrl.policy_registry import policy_factory
from dpaftg_ctrl.types import FastObservation, Frame, GripperState, Intrinsics, JointState, SlowObservation, Wrench

H = 16
DIFF = ("diffusion: {unet_channels: [16, 32], step_embed_dim: 8, image_feature_dim: 4, force_feature_dim: 4, "
        "force_channels: 4, train_steps: 20, ddim_steps: 4, train: {epochs: 2, batch_size: 16}}")
DATA = f"data: {{horizon: {H}, image_size: [16, 16], val_fraction: 0.25}}"
CONFIGS = {
    "dp": f"policy: dp\n{DATA}\n{DIFF}",
    "dp_force": f"policy: dp_force\n{DATA}\n{DIFF}",
    "rdp": f"policy: rdp\n{DATA}\ntokenizer: {{latent_dim: 4, channels: 16, decoder_hidden: 32, "
           f"train: {{epochs: 3, batch_size: 32}}}}\n{DIFF}",
    "bc": "policy: bc\ndata: {image_size: [16, 16], window_stride: 3}\nimage_feature_dim: 4\nhidden: 32\n"
          "train: {epochs: 2, batch_size: 64}",
}
INTR = Intrinsics(16, 16, 20.0, 20.0, 8.0, 8.0)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("baselines")
    write_toy_store(root / "store", episodes=4, windows=6, camera=True)
    for name, text in CONFIGS.items():
        train_baseline(parse_baseline_config(text), root / "store", root / name, progress=False)
    return root


def _slow(seed: int = 0, t: float = 1.0) -> SlowObservation:
    rng = np.random.default_rng(seed)
    return SlowObservation(t, {"cam": [Frame(t, rng.integers(0, 255, (16, 16, 3), dtype=np.uint8), INTR)]},
                           {"arm": rng.normal(size=(12, DOF)) * 0.1}, {"ft": rng.normal(size=(12, 6)) * 5},
                           np.zeros(12))


def _fast(t: float, force=(0.0, 0.0, 5.0), q=None) -> FastObservation:
    q = np.zeros(DOF) if q is None else np.asarray(q, dtype=float)
    return FastObservation(t, {"arm": JointState(t, q, np.zeros(DOF))}, {"ft": Wrench(t, force, np.zeros(3))},
                           {"grip": GripperState(t, 0.04)})


def _vec(action) -> np.ndarray:
    return np.concatenate([action.joint_velocities["arm"], [action.gripper["grip"].width]])


def _rollout(policy, seed: int = 3, ticks: int = 30) -> tuple[list[np.ndarray], np.ndarray]:
    policy.reset(seed=seed)
    plans, outs, plan = [], [], None
    for k in range(ticks):
        t = 1.0 + k / 60.0
        if k % 12 == 0:
            plan = policy.plan(_slow(k, t))
            plans.append(np.asarray(plan.payload))
        outs.append(_vec(policy.act(plan, _fast(t, force=(0.0, 0.0, 5.0 + k)))))
    return plans, np.stack(outs)


@pytest.mark.parametrize("name", list(CONFIGS))
def test_trained_checkpoint_loads_twice_to_identical_outputs(trained, name):
    meta = json.loads((trained / name / "config.json").read_text())
    assert meta["policy"] == name and meta["format_version"] == 1
    assert not list((trained / name).rglob("*.pt")) and not list((trained / name).rglob("*.pkl"))
    assert all(len(h["loss"]) >= 2 for h in meta["history"].values())
    p1 = policy_factory(name)(None, trained / name)
    p2 = policy_factory(name)(None, trained / name)
    plans1, out1 = _rollout(p1)
    plans2, out2 = _rollout(p2)
    for a, b in zip(plans1, plans2, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(out1, out2)
    assert np.all(np.isfinite(out1))
    assert np.all(out1[:, -1] >= 0.0)  # gripper widths never negative


def test_plan_payload_shapes_and_requirements(trained):
    shapes = {"dp": (H, DOF + 1), "dp_force": (H, DOF + 1), "rdp": (H // 4, 4), "bc": (4,)}
    for name, shape in shapes.items():
        policy = policy_factory(name)(None, trained / name)
        plan = policy.plan(_slow())
        assert np.shape(plan.payload) == shape, name
        req = policy.requirements
        assert req.cameras == ("cam",) and req.image_size == (16, 16)
        assert req.act_hz == (20.0 if name == "rdp" else None)
        action = policy.act(plan, _fast(1.0))
        assert action.joint_velocities["arm"].shape == (DOF,) and set(action.gripper) == {"grip"}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_before_the_first_plan_the_arms_stand_still_and_the_gripper_holds(trained, name):
    action = policy_factory(name)(None, trained / name).act(None, _fast(0.5))
    np.testing.assert_array_equal(action.joint_velocities["arm"], np.zeros(DOF))
    assert action.gripper["grip"].width == pytest.approx(0.04)


@pytest.mark.parametrize("name", ["dp", "dp_force"])
def test_dp_plays_the_chunk_open_loop_whatever_the_force(trained, name):
    policy = policy_factory(name)(None, trained / name)
    plan = policy.plan(_slow())
    chunk = np.asarray(plan.payload)
    for k in (0, 1, 5, H - 1):
        t = plan.stamp + k / 60.0
        calm = _vec(policy.act(plan, _fast(t, force=(0.0, 0.0, 1.0))))
        spike = _vec(policy.act(plan, _fast(t, force=(80.0, -50.0, 120.0), q=np.full(DOF, 0.3))))
        np.testing.assert_array_equal(calm, spike)  # blind to the force transient inside the chunk
        np.testing.assert_allclose(calm[:DOF], chunk[k, :DOF])
    past = policy.act(plan, _fast(plan.stamp + (H + 3) / 60.0))
    np.testing.assert_array_equal(past.joint_velocities["arm"], np.zeros(DOF))  # chunk used up: stand still


def test_dp_force_is_conditioned_on_force_history_and_dp_vanilla_is_not(trained):
    slow = _slow()
    louder = SlowObservation(slow.stamp, slow.images, slow.joint_history,
                             {"ft": np.asarray(slow.wrench_history["ft"]) * 4 + 10}, slow.history_stamps)
    for name, differs in (("dp", False), ("dp_force", True)):
        policy = policy_factory(name)(None, trained / name)
        policy.reset(seed=1)
        a = np.asarray(policy.plan(slow).payload)
        policy.reset(seed=1)
        b = np.asarray(policy.plan(louder).payload)
        assert (not np.array_equal(a, b)) is differs, name


def test_rdp_decodes_the_latent_chunk_at_20_hz_with_the_newest_wrench(trained):
    policy = policy_factory("rdp")(None, trained / "rdp")
    assert policy.requirements.act_hz == 20.0
    plan = policy.plan(_slow())
    dec = policy.model.tokenizer.decoder
    z = torch.from_numpy(policy._latent_norm.normalize(np.asarray(plan.payload))).float()[None]
    wrench_norm = policy.io.norm["wrench"]
    for call in range(4):  # the runtime calls act every third 60 Hz tick: chunk rows 0, 3, 6, 9
        t = plan.stamp + call / 20.0
        force = np.array([0.0, 2.0 * call, 5.0 + 10 * call])
        got = _vec(policy.act(plan, _fast(t, force=force)))
        f = torch.from_numpy(wrench_norm.normalize(np.concatenate([force, np.zeros(3)]))).float()
        with torch.no_grad():
            ref = dec(z, torch.tensor([[3 * call]]), f[None, None])[0, 0].double().numpy()
        ref = ref * policy.io.out_std + policy.io.out_mean
        np.testing.assert_allclose(got[:DOF], ref[:DOF], rtol=1e-5, atol=1e-6)
    t = plan.stamp + 0.1
    calm = _vec(policy.act(plan, _fast(t, force=(0.0, 0.0, 1.0))))
    spike = _vec(policy.act(plan, _fast(t, force=(0.0, 0.0, 60.0))))
    assert not np.array_equal(calm, spike)  # reactive within the chunk


def test_bc_is_deterministic_and_closed_loop(trained):
    policy = policy_factory("bc")(None, trained / "bc")
    plan = policy.plan(_slow())
    assert plan.info["skill"] == -1
    a = [_vec(policy.act(plan, _fast(1.0, force=(1.0, 2.0, 3.0)))) for _ in range(3)]
    np.testing.assert_array_equal(a[0], a[1])
    np.testing.assert_array_equal(a[0], a[2])
    other = _vec(policy.act(plan, _fast(1.0, force=(1.0, 2.0, 40.0))))
    assert not np.array_equal(a[0], other)


@pytest.mark.parametrize("name", ["dp", "rdp", "bc"])
def test_checkpoint_whose_config_does_not_match_its_weights_is_refused(trained, tmp_path, name):
    bad = tmp_path / name
    shutil.copytree(trained / name, bad)
    meta = json.loads((bad / "config.json").read_text())
    if name == "bc":
        meta["config"]["hidden"] = 48
    elif name == "rdp":
        meta["config"]["tokenizer"]["decoder_hidden"] = 48
    else:
        meta["config"]["diffusion"]["unet_channels"] = [16, 48]
    (bad / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="do not match"):
        policy_factory(name)(None, bad)


def test_checkpoint_of_another_policy_or_half_trained_is_refused(trained, tmp_path):
    with pytest.raises(CheckpointError, match="policy 'dp'"):
        policy_factory("rdp")(None, trained / "dp")
    with pytest.raises(CheckpointError, match="policy 'bc'"):
        policy_factory("dp")(None, trained / "bc")
    half = tmp_path / "half"
    shutil.copytree(trained / "rdp", half)
    meta = json.loads((half / "config.json").read_text())
    meta["stages_done"] = ["tokenizer"]
    (half / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="not fully trained"):
        policy_factory("rdp")(None, half)
    with pytest.raises(ValueError, match="needs a trained checkpoint"):
        policy_factory("bc")(None, None)


def test_a_cell_other_than_the_data_is_refused(trained):
    cell = load_cell_config("configs/cells/sim_pair.yaml")
    for name in CONFIGS:
        with pytest.raises(ValueError, match="does not match the policy's data"):
            policy_factory(name)(cell, trained / name)


def test_bad_plan_payloads_are_refused(trained):
    for name in ("dp", "rdp", "bc"):
        policy = policy_factory(name)(None, trained / name)
        with pytest.raises(ValueError, match="payload"):
            policy.act(Plan(1.0, np.zeros(3)), _fast(1.0))


def test_policy_config_files_are_the_built_in_defaults():
    models = {"dp": DiffusionPolicyConfig, "dp_force": DiffusionPolicyConfig, "rdp": RdpConfig, "bc": BcConfig}
    for name, model in models.items():
        assert load_baseline_config(f"configs/policies/{name}.yaml").model_dump() == \
            model(policy=name).model_dump(), name


def test_bad_baseline_config_is_refused_with_its_line():
    with pytest.raises(ConfigError, match=r"<string>:3: tokenizer.downsample"):
        parse_baseline_config("policy: rdp\ntokenizer:\n  downsample: 3\n")
    with pytest.raises(ConfigError, match="not a baseline"):
        parse_baseline_config("policy: dppp\n")


def test_train_command_dispatches_on_the_policy_key(tmp_path, capsys):
    write_toy_store(tmp_path / "store", episodes=3, windows=4, camera=False)
    (tmp_path / "dp.yaml").write_text(CONFIGS["dp_force"].replace("image_size: [16, 16], ", ""))
    args = ["train", "--config", str(tmp_path / "dp.yaml"), "--data", str(tmp_path / "store"), "--out",
            str(tmp_path / "out"), "--no-progress"]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["policy"] == "dp_force" and summary["stages_done"] == ["diffusion"]
    assert (tmp_path / "out" / "plots" / "diffusion.png").stat().st_size > 0
    before = (tmp_path / "out" / "model.safetensors").read_bytes()
    assert main([*args, "--resume"]) == 0  # every stage done: nothing retrained
    assert (tmp_path / "out" / "model.safetensors").read_bytes() == before
    assert main([*args, "--stage", "motion"]) == 2
    assert "--stage" in capsys.readouterr().err
    assert main([*args[:-2], str(tmp_path / "out2"), "--from", str(tmp_path / "out"), "--no-progress"]) == 2
    assert "--from" in capsys.readouterr().err and not (tmp_path / "out2").exists()
    policy = policy_factory("dp_force")(None, tmp_path / "out")
    assert policy.requirements.cameras == ()
    slow = SlowObservation(1.0, {}, {"arm": np.zeros((12, DOF))}, {"ft": np.zeros((12, 6))}, np.zeros(12))
    assert np.asarray(policy.plan(slow).payload).shape == (H, DOF + 1)


@pytest.mark.parametrize("name", ["dp_force", "rdp"])
def test_non_finite_slow_history_is_refused_before_the_network(trained, name):
    policy = policy_factory(name)(None, trained / name)
    slow = _slow()
    hist = np.array(slow.joint_history["arm"])
    hist[3, 1] = np.nan
    bad = SlowObservation(slow.stamp, slow.images, {"arm": hist}, slow.wrench_history, slow.history_stamps)
    with pytest.raises(ValueError, match="NaN or inf"):
        policy.plan(bad)
    missing = SlowObservation(slow.stamp, {}, slow.joint_history, slow.wrench_history, slow.history_stamps)
    with pytest.raises(ValueError, match="no frame from camera 'cam'"):
        policy.plan(missing)
