"""``dpaftg train`` and ``dpaftg bench policy`` end to end through the CLI; resume; the default config file."""

from __future__ import annotations

import json

from policy_toys import write_toy_store

from dpaftg_ctrl.cli import main
from dpaftg_ctrl.policies.config import DpaftgConfig, load_policy_config

SMALL = """
policy: dpaftg
data: {horizon: 12, history_steps: 12, window_stride: 6, val_fraction: 0.25, image_size: [16, 16]}
vqvae: {codebook_size: 8, latent_dim: 4, encoder_channels: 8, hidden_dim: 16, head_hidden: 16,
        train: {epochs: 2, batch_size: 32}}
planner: {unet_channels: [16, 32], step_embed_dim: 8, image_feature_dim: 4, force_feature_dim: 4,
          force_channels: 4, train_steps: 20, ddim_steps: 4, train: {epochs: 2, batch_size: 16}}
motion: {train: {epochs: 2, batch_size: 32}}
"""


def test_default_config_file_is_the_built_in_default():
    cfg = load_policy_config("configs/policies/dpaftg.yaml")
    assert cfg.model_dump() == DpaftgConfig().model_dump()
    # budgets are counted in epochs, so the same config trains the same model on any machine
    assert all(t.max_minutes is None for t in (cfg.vqvae.train, cfg.planner.train, cfg.motion.train))


def test_train_command_runs_all_stages_writes_plots_and_resumes(tmp_path, capsys):
    write_toy_store(tmp_path / "store", episodes=4, windows=5, camera=True)
    (tmp_path / "p.yaml").write_text(SMALL)
    args = ["train", "--config", str(tmp_path / "p.yaml"), "--data", str(tmp_path / "store"), "--out",
            str(tmp_path / "out"), "--no-progress"]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["stages_done"] == ["vqvae", "planner", "motion"]
    for stage in ("vqvae", "planner", "motion"):
        assert (tmp_path / "out" / "plots" / f"{stage}.png").stat().st_size > 0
        assert (tmp_path / "out" / "state" / stage / "state.safetensors").is_file()
    meta = json.loads((tmp_path / "out" / "config.json").read_text())
    assert meta["policy"] == "dpaftg" and meta["format_version"] == 1
    assert set(meta["normalizers"]) >= {"action", "gripper", "wrench", "q", "qd", "latent"}
    assert len(meta["history"]["vqvae"]["loss"]) == 2 and "val_loss" in meta["history"]["motion"]
    assert not list((tmp_path / "out").rglob("*.pt")) and not list((tmp_path / "out").rglob("*.pkl"))
    # resume: every stage is done, nothing retrained, same weights
    before = (tmp_path / "out" / "model.safetensors").read_bytes()
    assert main([*args, "--resume"]) == 0
    assert (tmp_path / "out" / "model.safetensors").read_bytes() == before
    # one stage again by name (retrained from the stored VQ-VAE and planner)
    assert main([*args, "--stage", "motion"]) == 0
    assert (tmp_path / "out" / "model.safetensors").read_bytes() != before
    capsys.readouterr()
    # that stage may change its own settings (the checkpoint records them), and nothing else
    assert main([*args, "--stage", "motion", "--set", "motion.train.epochs=3"]) == 0
    meta = json.loads((tmp_path / "out" / "config.json").read_text())
    assert meta["config"]["motion"]["train"]["epochs"] == 3 and len(meta["history"]["motion"]["loss"]) == 3
    assert meta["stages_done"] == ["vqvae", "planner", "motion"]
    capsys.readouterr()
    assert main([*args, "--stage", "motion", "--set", "planner.lead_steps=3"]) == 2
    err = capsys.readouterr().err
    assert "planner.lead_steps" in err and "motion.train" not in err and "own section" in err
    # a new VQ-VAE leaves the planner and pi_motion that were made from the old one undone
    summary = main([*args, "--stage", "vqvae", "--set", "motion.train.epochs=3"])
    assert summary == 0
    assert json.loads(capsys.readouterr().out)["stages_done"] == ["vqvae"]


def test_train_from_a_trained_checkpoint_makes_an_ablation_beside_it(tmp_path, capsys):
    write_toy_store(tmp_path / "store", episodes=4, windows=5, camera=True)
    (tmp_path / "p.yaml").write_text(SMALL)
    args = ["train", "--config", str(tmp_path / "p.yaml"), "--data", str(tmp_path / "store"), "--no-progress"]
    assert main([*args, "--out", str(tmp_path / "full")]) == 0
    full = {f: (tmp_path / "full" / f).read_bytes() for f in ("config.json", "model.safetensors")}
    derive = [*args, "--out", str(tmp_path / "nf"), "--from", str(tmp_path / "full")]
    capsys.readouterr()
    assert main(derive) == 2  # which stage to train again must be said
    assert "--from needs --stage" in capsys.readouterr().err and not (tmp_path / "nf").exists()
    assert main([*derive, "--stage", "motion", "--set", "ablation.no_force=true"]) == 0
    meta = json.loads((tmp_path / "nf" / "config.json").read_text())
    assert meta["config"]["ablation"]["no_force"] is True and meta["stages_done"] == ["vqvae", "planner", "motion"]
    assert {f: (tmp_path / "full" / f).read_bytes() for f in full} == full  # the source is left as it was
    capsys.readouterr()
    # a checkpoint already there is not overwritten by another one
    assert main([*derive, "--stage", "motion", "--set", "ablation.no_transfer=true"]) == 2
    assert "already holds a checkpoint" in capsys.readouterr().err
    assert main([*args, "--out", str(tmp_path / "x"), "--from", str(tmp_path / "none"), "--stage", "motion"]) == 2
    assert "no checkpoint there" in capsys.readouterr().err
    # a checkpoint written before a config key existed (here: the trainer's EMA settings) is the same config
    # where the key is at its default
    old = tmp_path / "old"
    old.mkdir()
    (old / "model.safetensors").write_bytes(full["model.safetensors"])
    meta = json.loads(full["config.json"])
    for section in ("vqvae", "planner", "motion"):
        for key in ("ema_power", "ema_max_decay"):
            meta["config"][section]["train"].pop(key)
    (old / "config.json").write_text(json.dumps(meta))
    assert main([*args, "--out", str(tmp_path / "from_old"), "--from", str(old), "--stage", "motion"]) == 0
    capsys.readouterr()
    # demonstrations that are not there: refused before anything is copied into --out
    nodata = ["train", "--config", str(tmp_path / "p.yaml"), "--data", str(tmp_path / "gone"), "--no-progress"]
    assert main([*nodata, "--out", str(tmp_path / "y"), "--from", str(tmp_path / "full"), "--stage", "motion"]) == 2
    assert "no episode store" in capsys.readouterr().err and not (tmp_path / "y").exists()


def test_train_command_reports_a_bad_config_with_its_line(tmp_path, capsys):
    (tmp_path / "bad.yaml").write_text("vqvae:\n  codebook_size: 1\n")
    assert main(["train", "--config", str(tmp_path / "bad.yaml"), "--data", str(tmp_path), "--out",
                 str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "codebook_size" in err and ":2" in err


def test_train_command_refuses_a_missing_store(tmp_path, capsys):
    (tmp_path / "p.yaml").write_text(SMALL)
    assert main(["train", "--config", str(tmp_path / "p.yaml"), "--data", str(tmp_path / "none"), "--out",
                 str(tmp_path / "o"), "--no-progress"]) == 2
    assert "no episode store" in capsys.readouterr().err


def test_bench_policy_writes_the_documented_json(tmp_path, capsys):
    out = tmp_path / "b.json"
    assert main(["bench", "policy", "--ticks", "300", "--plans", "2", "--ddpm-plans", "1", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert set(res["motion_tick_us"]) >= {"median", "p99"}
    assert set(res["planner_ms"]["ddpm100"]) >= {"median", "p99"}
    assert set(res["planner_ms"]["ddim"]) >= {"steps", "median", "p99"} and res["planner_ms"]["ddim"]["steps"] == 8
    assert res["setup"]["cameras"] == ["global_left", "global_right", "chisel_wrist", "gripper_wrist"]
    assert "pi_motion tick" in capsys.readouterr().out


def test_time_budget_stops_a_stage_mid_epoch():
    import torch

    from dpaftg_ctrl.policies.config import TrainConfig
    from dpaftg_ctrl.policies.training.trainer import train_loop

    lin = torch.nn.Linear(2, 1)
    calls = []

    def step(idx):
        calls.append(len(idx))
        return {"loss": lin(torch.randn(len(idx), 2)).pow(2).mean()}

    res = train_loop("t", lin, lin.parameters(), step, 1000, cfg=TrainConfig(epochs=5, batch_size=10,
                                                                             max_minutes=1e-9),
                     generator=torch.Generator().manual_seed(0), progress=False)
    assert res.stopped == "time budget" and res.epochs == 1 and len(calls) <= 1
