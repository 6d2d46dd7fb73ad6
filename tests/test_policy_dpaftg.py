"""DPA-FTG as a two-rate policy: checkpoint round trip, refusals, safe outputs, the paper's ablations."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from policy_toys import DOF, toy_config, write_toy_store

from dpaftg_ctrl.policies.checkpoint import CheckpointError
from dpaftg_ctrl.policies.dpaftg import load_policy
from dpaftg_ctrl.policies.training.pipeline import run_training
from dpaftg_ctrl.policy import Plan
from dpaftg_ctrl.policy_registry import policy_factory
from dpaftg_ctrl.types import FastObservation, Frame, GripperState, Intrinsics, JointState, SlowObservation, Wrench

FAST_EPOCHS = {"vqvae": {"codebook_size": 8, "latent_dim": 4, "encoder_channels": 16, "hidden_dim": 32,
                         "head_hidden": 32, "train": {"epochs": 3, "batch_size": 32}}}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("dpaftg")
    write_toy_store(root / "store", episodes=4, windows=6, camera=True)
    run_training(toy_config(**FAST_EPOCHS), root / "store", root / "ckpt", progress=False)
    return root


def _obs(seed: int = 0):
    rng = np.random.default_rng(seed)
    intr = Intrinsics(16, 16, 20.0, 20.0, 8.0, 8.0)
    slow = SlowObservation(1.0, {"cam": [Frame(1.0, rng.integers(0, 255, (16, 16, 3), dtype=np.uint8), intr)]},
                           {"arm": rng.normal(size=(12, DOF)) * 0.1}, {"ft": rng.normal(size=(12, 6))}, np.zeros(12))
    fast = FastObservation(1.0, {"arm": JointState(1.0, rng.normal(size=DOF) * 0.1, rng.normal(size=DOF) * 0.1)},
                           {"ft": Wrench(1.0, rng.normal(size=3), rng.normal(size=3))},
                           {"grip": GripperState(1.0, 0.04)})
    return slow, fast


def _rollout(policy, steps: int = 30):
    slow, fast = _obs()
    policy.reset(seed=3)
    outs, plan = [], None
    for i in range(steps):
        if i % 12 == 0:
            plan = policy.plan(slow)
        a = policy.act(plan, fast)
        outs.append(np.concatenate([a.to_vector(["arm"]), [a.gripper["grip"].width]]))
    return plan, np.stack(outs)


def test_registered_factory_loads_the_checkpoint_and_repeats_exactly(trained):
    factory = policy_factory("dpaftg")
    p1 = factory(None, trained / "ckpt")
    p2 = load_policy(None, trained / "ckpt")
    plan1, out1 = _rollout(p1)
    plan2, out2 = _rollout(p2)
    np.testing.assert_array_equal(plan1.payload, plan2.payload)
    np.testing.assert_array_equal(out1, out2)
    assert np.all(np.isfinite(out1))
    assert 0 <= plan1.info["skill"] < 8
    codebook = p1.model.vqvae.codebook.embed.detach().double().numpy()
    assert np.min(np.abs(codebook - plan1.payload[None]).sum(1)) == 0.0  # published latent is a code
    assert p1.requirements.cameras == ("cam",) and p1.requirements.history_steps == 12


def test_ddpm_and_ddim_both_plan(trained):
    slow, _ = _obs()
    for sampler in ("ddpm", "ddim"):
        plan = load_policy(None, trained / "ckpt", sampler=sampler).plan(slow)
        assert plan.info["sampler"] == sampler and plan.payload.shape == (4,)


def test_checkpoint_with_a_mismatching_config_is_refused(trained, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(trained / "ckpt", bad)
    meta = json.loads((bad / "config.json").read_text())
    meta["config"]["vqvae"]["hidden_dim"] = 48
    (bad / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=r"do not match.*hidden|do not match"):
        load_policy(None, bad)
    meta["config"]["vqvae"]["hidden_dim"] = "many"
    (bad / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="invalid policy config"):
        load_policy(None, bad)
    meta["policy"] = "rdp"
    (bad / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="policy 'rdp'"):
        load_policy(None, bad)


def test_a_cell_of_other_dimensions_is_refused(trained):
    from dpaftg_ctrl.config import load_cell_config

    cell = load_cell_config("configs/cells/sim_pair.yaml")
    with pytest.raises(ValueError, match="does not match the policy"):
        load_policy(cell, trained / "ckpt")


def test_bad_fast_input_raises_and_no_plan_gives_zero_velocity(trained):
    policy = load_policy(None, trained / "ckpt")
    slow, fast = _obs()
    a = policy.act(None, fast)
    assert np.all(a.joint_velocities["arm"] == 0) and a.gripper["grip"].width == pytest.approx(0.04)
    plan = policy.plan(slow)
    nan_fast = FastObservation(1.0, {"arm": JointState(1.0, np.zeros(DOF), np.zeros(DOF))},
                               {"ft": Wrench(1.0, np.zeros(3), np.zeros(3))})
    object.__setattr__(nan_fast.joints["arm"], "q", np.array([np.nan, 0.0, 0.0]))
    before = policy.act(plan, fast)
    h = policy.stepper.h.copy()
    with pytest.raises(ValueError, match="non-finite fast observation"):
        policy.act(plan, nan_fast)
    np.testing.assert_array_equal(policy.stepper.h, h)  # state untouched: the next tick is clean
    assert np.all(np.isfinite(policy.act(plan, fast).joint_velocities["arm"])) and before is not None
    with pytest.raises(ValueError, match="payload"):
        policy.act(Plan(1.0, np.array([np.nan] * 4)), fast)
    missing = FastObservation(1.0, {}, {})
    with pytest.raises(ValueError, match="no device"):
        policy.act(plan, missing)


def test_partially_trained_checkpoint_is_not_a_policy(tmp_path):
    write_toy_store(tmp_path / "store", episodes=3, windows=4)
    run_training(toy_config(**FAST_EPOCHS), tmp_path / "store", tmp_path / "ckpt", stages=("vqvae",),
                 progress=False)
    with pytest.raises(CheckpointError, match="not fully trained"):
        load_policy(None, tmp_path / "ckpt")
    with pytest.raises(ValueError, match="needs stage 'planner'"):
        run_training(toy_config(**FAST_EPOCHS), tmp_path / "store", tmp_path / "ckpt", stages=("motion",),
                     progress=False)


@pytest.mark.parametrize("ablation", [{"fixed_skill": 2}, {"fixed_skill": "most_used"}, {"no_force": True},
                                      {"no_vq": True}, {"no_transfer": True}])
def test_each_ablation_trains_and_acts(tmp_path, ablation):
    write_toy_store(tmp_path / "store", episodes=3, windows=4)
    cfg = toy_config(**FAST_EPOCHS, ablation=ablation,
                     planner={**toy_config().planner.model_dump(), "train": {"epochs": 1, "batch_size": 32}},
                     motion={"train": {"epochs": 1, "batch_size": 32}})
    meta = run_training(cfg, tmp_path / "store", tmp_path / "ckpt", progress=False)
    policy = load_policy(None, tmp_path / "ckpt")
    slow, fast = _obs()
    plan = policy.plan(slow)
    a = policy.act(plan, fast)
    assert np.all(np.isfinite(a.joint_velocities["arm"]))
    if "fixed_skill" in ablation:
        assert "planner" not in meta["stages_done"] and policy.requirements.cameras == ()
        expected = 2 if ablation["fixed_skill"] == 2 else meta["fixed_skill"]
        assert plan.info["skill"] == expected
    if ablation.get("no_force"):
        assert policy.model.motion.fast_dim == 2 * DOF
    if ablation.get("no_vq"):
        assert plan.info["skill"] == -1
    if ablation.get("no_transfer"):
        assert meta["stage_info"]["motion"]["transferred"] is False


def _tensors(ckpt):
    from safetensors.numpy import load_file

    return load_file(str(ckpt / "model.safetensors"))


@pytest.mark.parametrize(("stage", "ablation"), [("motion", {"no_force": True}), ("motion", {"no_transfer": True}),
                                                 ("planner", {"fixed_skill": "most_used"})])
def test_an_ablation_made_from_the_full_checkpoint_keeps_its_other_stages(trained, tmp_path, stage, ablation):
    """Retraining the ablated part by name: the ablation differs from the full method there and only there."""
    ckpt = tmp_path / "ckpt"
    shutil.copytree(trained / "ckpt", ckpt)
    full = _tensors(trained / "ckpt")
    cfg = toy_config(**FAST_EPOCHS, ablation=ablation)
    meta = run_training(cfg, trained / "store", ckpt, stages=(stage,), progress=False)
    ablated = _tensors(ckpt)
    kept = ("vqvae.", "planner.") if stage == "motion" else ("vqvae.", "motion.")
    for key, value in full.items():
        if key.startswith(kept):
            np.testing.assert_array_equal(ablated[key], value, err_msg=key)
    assert meta["config"]["ablation"] == {**meta["config"]["ablation"], **ablation}
    policy = load_policy(None, ckpt)
    slow, fast = _obs()
    plan = policy.plan(slow)
    assert np.all(np.isfinite(policy.act(plan, fast).joint_velocities["arm"]))
    if stage == "planner":
        assert meta["stages_done"] == ["vqvae", "motion"] and not any(k.startswith("planner.") for k in ablated)
        counts = meta["stage_info"]["vqvae"]["codebook_usage"]["counts"]
        assert plan.info["skill"] == meta["fixed_skill"] == int(np.argmax(counts))
    else:
        assert any(not np.array_equal(ablated[k], full[k]) for k in full if k.startswith("motion."))
        assert meta["stage_info"]["motion"]["transferred"] is not ablation.get("no_transfer", False)
    if ablation.get("no_force"):
        assert policy.model.motion.fast_dim == 2 * DOF


def test_a_planner_of_another_shape_is_retrained_from_its_initialisation(trained, tmp_path):
    """``--stage planner`` with a config that changes the planner's shapes (no joint history, the images at
    another size): the planner starts afresh, the VQ-VAE and pi_motion are kept weight for weight."""
    shutil.copytree(trained / "ckpt", tmp_path / "ckpt")
    full = _tensors(trained / "ckpt")
    base = toy_config(**FAST_EPOCHS)
    planner = {**base.planner.model_dump(), "joint_history": False, "train": {"epochs": 1, "batch_size": 32}}
    data = {**base.data.model_dump(), "image_size": (24, 24)}
    meta = run_training(toy_config(**FAST_EPOCHS, planner=planner, data=data), trained / "store",
                        tmp_path / "ckpt", stages=("planner",), progress=False)
    new = _tensors(tmp_path / "ckpt")
    for key, value in full.items():
        if key.startswith(("vqvae.", "motion.")):
            np.testing.assert_array_equal(new[key], value, err_msg=key)
    first = "planner.encoder.force_net.net.0.weight"
    assert new[first].shape[1] < full[first].shape[1]  # the history CNN reads the force alone now
    assert meta["config"]["planner"]["joint_history"] is False and meta["config"]["data"]["image_size"] == [24, 24]
    assert len(meta["history"]["planner"]["loss"]) == 1
    policy = load_policy(None, tmp_path / "ckpt")
    slow, fast = _obs()
    assert np.all(np.isfinite(policy.act(policy.plan(slow), fast).joint_velocities["arm"]))
    # the images' size is the planner's alone: retraining pi_motion may not change it
    shutil.copytree(trained / "ckpt", tmp_path / "other")
    with pytest.raises(ValueError, match=r"data\.image_size"):
        run_training(toy_config(**FAST_EPOCHS, data=data), trained / "store", tmp_path / "other",
                     stages=("motion",), progress=False)


def test_a_named_planner_continues_from_the_stored_one_unless_reinit(trained, tmp_path):
    full = _tensors(trained / "ckpt")
    base = toy_config(**FAST_EPOCHS)
    # a learning rate of 1e-12: the epoch leaves the planner where it started
    cfg = toy_config(**FAST_EPOCHS, planner={**base.planner.model_dump(),
                                             "train": {"epochs": 1, "batch_size": 32, "lr": 1e-12}})
    planners = {}
    for reinit in (False, True):
        ckpt = tmp_path / f"reinit_{reinit}"
        shutil.copytree(trained / "ckpt", ckpt)
        run_training(cfg, trained / "store", ckpt, stages=("planner",), progress=False, reinit=reinit)
        new = _tensors(ckpt)
        for key, value in full.items():
            if key.startswith(("vqvae.", "motion.")):
                np.testing.assert_array_equal(new[key], value, err_msg=key)
        planners[reinit] = {k: v for k, v in new.items() if k.startswith("planner.")}
    for key, value in planners[False].items():
        np.testing.assert_allclose(value, full[key], atol=1e-6, err_msg=key)
    assert sum(not np.allclose(v, full[k], atol=1e-3) for k, v in planners[True].items()) > len(planners[True]) // 2


def test_executor_targets_are_the_codes_pi_motion_reproduces_each_window_best(trained, tmp_path):
    """planner.targets=executor: every planner sample's code is the one under which the trained pi_motion,
    teacher-forced on the window, errs least -- never more than under the encoder's code; the planner stage
    records how often the two agree, and is refused before pi_motion is trained."""
    import torch

    from dpaftg_ctrl.policies.checkpoint import read_checkpoint
    from dpaftg_ctrl.policies.data.episodes import load_episodes
    from dpaftg_ctrl.policies.data.normalizer import NormalizerSet
    from dpaftg_ctrl.policies.data.windows import normalised_rows
    from dpaftg_ctrl.policies.model import DpaftgModel
    from dpaftg_ctrl.policies.training.stages import StageData, _contexts, executor_latents, window_latents

    meta, tensors = read_checkpoint(trained / "ckpt", "dpaftg", torch.device("cpu"))
    cfg = toy_config(**FAST_EPOCHS)
    spec, eps = load_episodes(trained / "store", image_size=cfg.data.image_size)
    model = DpaftgModel(cfg, spec)
    model.load_state_dict(tensors)
    norms = NormalizerSet.from_dict(meta["normalizers"])
    ctx = _contexts(StageData(spec, eps, [], norms), cfg, eps)
    cpu = torch.device("cpu")
    _, enc = window_latents(model, eps, norms, ctx.target_starts, ctx.episode, device=cpu)
    z, exe = executor_latents(model, eps, norms, ctx.target_starts, ctx.episode, device=cpu)
    codebook = model.vqvae.codebook.embed.detach()
    assert torch.equal(z[:, 0], codebook[exe[:, 0]])
    h = cfg.data.horizon
    model.motion.eval()
    for n in range(0, len(ctx), max(1, len(ctx) // 6)):
        rows = normalised_rows(eps[int(ctx.episode[n])], norms)
        sl = slice(int(ctx.target_starts[n, 0]), int(ctx.target_starts[n, 0]) + h)
        fast = torch.from_numpy(np.concatenate([rows["force"][sl], rows["q"][sl], rows["qd"][sl]], 1)).float()[None]
        act = torch.from_numpy(rows["act"][sl]).float()[None]

        def err(k: int, fast=fast, act=act) -> float:
            with torch.no_grad():
                pred, _ = model.motion(codebook[k].expand(1, h, -1), fast)
            return float(((pred - act) ** 2).mean())
        errs = [err(k) for k in range(len(codebook))]
        assert int(exe[n, 0]) == int(np.argmin(errs)) and errs[int(exe[n, 0])] <= errs[int(enc[n, 0])]
    shutil.copytree(trained / "ckpt", tmp_path / "ckpt")
    base = cfg.planner.model_dump()
    exe_cfg = toy_config(**FAST_EPOCHS, planner={**base, "targets": "executor",
                                                 "train": {"epochs": 1, "batch_size": 32}})
    meta = run_training(exe_cfg, trained / "store", tmp_path / "ckpt", stages=("planner",), progress=False,
                        reinit=True)
    info = meta["stage_info"]["planner"]
    assert info["targets"] == "executor" and 0.0 <= info["executor_code_agreement"]["train"] <= 1.0
    with pytest.raises(ValueError, match="train pi_motion first"):
        run_training(exe_cfg, trained / "store", tmp_path / "fresh", progress=False)


def test_an_ablation_is_refused_from_another_stage(trained, tmp_path):
    shutil.copytree(trained / "ckpt", tmp_path / "ckpt")
    with pytest.raises(ValueError, match=r"ablation\.no_force"):
        run_training(toy_config(**FAST_EPOCHS, ablation={"no_force": True}), trained / "store", tmp_path / "ckpt",
                     stages=("planner",), progress=False)


def test_plan_samples_publish_the_code_most_samples_snap_to(trained):
    policy = load_policy(None, trained / "ckpt", plan_samples=5)
    cb = policy._codebook
    near = lambda k, eps: cb[k] + eps  # noqa: E731
    latents = np.stack([near(2, 0.01), near(5, 0.0), near(2, -0.01), near(2, 0.02), near(5, 0.01)])
    assert policy.snap(policy._vote(latents))[1] == 2
    slow, _ = _obs()
    plan = policy.plan(slow)
    assert 0 <= plan.info["skill"] < len(cb)
    with pytest.raises(ValueError, match="plan_samples"):
        load_policy(None, trained / "ckpt", plan_samples=0)


def test_keep_votes_holds_the_previous_code_while_enough_draws_still_snap_to_it(trained):
    cb = load_policy(None, trained / "ckpt")._codebook
    latents = np.stack([cb[2] + 0.01, cb[5], cb[2] - 0.01, cb[2] + 0.02, cb[5] + 0.01])  # 3 votes for 2, 2 for 5
    for keep, expected in ((0, 2), (2, 5), (3, 2)):
        policy = load_policy(None, trained / "ckpt", plan_samples=5, keep_votes=keep)
        assert policy.snap(policy._vote(latents))[1] == 2  # no previous plan: the plain majority
        policy._last_code = 5
        assert policy.snap(policy._vote(latents))[1] == expected
        policy.reset()
        assert policy._last_code is None
    slow, _ = _obs()
    policy = load_policy(None, trained / "ckpt", plan_samples=5, keep_votes=2)
    plan = policy.plan(slow)
    assert policy._last_code == plan.info["skill"]
    with pytest.raises(ValueError, match="keep_votes"):
        load_policy(None, trained / "ckpt", plan_samples=5, keep_votes=6)


def test_grip_min_ticks_passes_a_closing_at_once_and_an_opening_once_it_persists(trained):
    raw = [0.05, 0.0, 0.01, 0.03, 0.0, 0.03, 0.03, 0.03, 0.03, 0.01, 0.06]
    assert load_policy(None, trained / "ckpt").grip_min_ticks == 6  # the config's default (motion.grip_min_ticks)
    plain = load_policy(None, trained / "ckpt", grip_min_ticks=1)
    np.testing.assert_allclose([plain._grip_widths(np.array([w]))[0] for w in raw], raw)  # N = 1: as predicted
    policy = load_policy(None, trained / "ckpt", grip_min_ticks=3)
    out = [policy._grip_widths(np.array([w]))[0] for w in raw]
    # the narrowest of the newest three: closings at once, a one-tick excursion never, an opening on its
    # third tick in a row
    np.testing.assert_allclose(out, [0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.03, 0.03, 0.01, 0.01])
    policy.reset()
    assert policy._grip_widths(np.array([0.03]))[0] == 0.03  # a new episode forgets the last one's widths
    with pytest.raises(ValueError, match="grip_min_ticks"):
        load_policy(None, trained / "ckpt", grip_min_ticks=0)


def test_no_path_means_the_shipped_checkpoint_and_a_missing_or_corrupt_one_is_refused(trained, tmp_path,
                                                                                     monkeypatch):
    from dpaftg_ctrl.policies import shipped

    monkeypatch.setattr(shipped, "SHIPPED_DIR", tmp_path)
    with pytest.raises(ValueError, match="no shipped 'dpaftg' checkpoint"):
        load_policy(None, None)
    shutil.copytree(trained / "ckpt", tmp_path / "dpaftg")
    _, out = _rollout(load_policy(None, None))
    assert np.all(np.isfinite(out))
    blob = (tmp_path / "dpaftg" / "model.safetensors").read_bytes()
    (tmp_path / "dpaftg" / "model.safetensors").write_bytes(blob[: len(blob) // 2])
    with pytest.raises(CheckpointError, match=r"model\.safetensors"):
        load_policy(None, None)


def test_the_policy_grips_with_the_force_its_demonstrations_commanded(tmp_path):
    from dpaftg_ctrl.policies.data import load_episodes

    write_toy_store(tmp_path / "store", episodes=3, windows=4, grip_force=[90.0, 110.0, None])
    spec, _ = load_episodes(tmp_path / "store")
    assert spec.gripper_force == (110.0,)  # the largest any episode recorded
    assert spec.to_dict()["gripper_force"] == [110.0]
    run_training(toy_config(**FAST_EPOCHS), tmp_path / "store", tmp_path / "ckpt", progress=False)
    policy = load_policy(None, tmp_path / "ckpt")
    slow, fast = _obs()
    policy.reset(seed=0)
    assert policy.act(None, fast).gripper["grip"].max_force == 110.0  # holding before the first plan, too
    assert policy.act(policy.plan(slow), fast).gripper["grip"].max_force == 110.0
    # demonstrations that recorded no force: the command's default, and the dataset dict keeps its old form
    write_toy_store(tmp_path / "plain", episodes=2, windows=4)
    spec, _ = load_episodes(tmp_path / "plain")
    assert spec.gripper_force is None and "gripper_force" not in spec.to_dict()
