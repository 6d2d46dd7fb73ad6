"""``dpaftg train --log tensorboard`` and ``--set``: event files beside the JSON history, the same training.

A logged run and a plain run of the same config and seed write the same weights and history (the log only
observes); the event files, read back with TensorBoard's own reader, hold each stage's step losses, epoch means,
validation and the VQ-VAE's codebook usage and perplexity.
"""

from __future__ import annotations

import json

import pytest
from policy_toys import write_toy_store

pytest.importorskip("torch", reason="the 'learning' extra is not installed")
pytest.importorskip("tensorboard", reason="the 'tensorboard' extra is not installed")

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from dpaftg_ctrl.cli import main

SMALL = """
policy: dpaftg
data: {horizon: 12, history_steps: 12, window_stride: 6, val_fraction: 0.25, image_size: [16, 16]}
vqvae: {codebook_size: 8, latent_dim: 4, encoder_channels: 8, hidden_dim: 16, head_hidden: 16,
        train: {epochs: 3, batch_size: 32}}
planner: {unet_channels: [16, 32], step_embed_dim: 8, image_feature_dim: 4, force_feature_dim: 4,
          force_channels: 4, train_steps: 20, ddim_steps: 4, train: {epochs: 3, batch_size: 16}}
motion: {train: {epochs: 3, batch_size: 32}}
"""


def _scalars(logdir) -> dict[str, list[tuple[int, float]]]:
    acc = EventAccumulator(str(logdir), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_tensorboard_log_beside_an_unchanged_training(tmp_path, capsys):
    write_toy_store(tmp_path / "store", episodes=4, windows=5, camera=True)
    (tmp_path / "p.yaml").write_text(SMALL)
    base = ["train", "--config", str(tmp_path / "p.yaml"), "--data", str(tmp_path / "store"), "--no-progress",
            "--set", "vqvae.train.epochs=2", "--set", "planner.train.epochs=1", "--set", "motion.train.epochs=1"]
    assert main([*base, "--out", str(tmp_path / "plain")]) == 0
    assert main([*base, "--out", str(tmp_path / "logged"), "--log", "tensorboard"]) == 0
    capsys.readouterr()
    plain, logged = tmp_path / "plain", tmp_path / "logged"
    assert not (plain / "tensorboard").exists()
    assert (logged / "model.safetensors").read_bytes() == (plain / "model.safetensors").read_bytes()
    history = json.loads((logged / "history.json").read_text())
    assert history == json.loads((plain / "history.json").read_text())
    assert len(history["vqvae"]["loss"]) == 2 and len(history["planner"]["loss"]) == 1  # the --set took
    assert list((logged / "tensorboard").glob("events.out.tfevents.*"))

    s = _scalars(logged / "tensorboard")
    # per epoch: exactly the JSON history's means, validation included
    for stage in ("vqvae", "planner", "motion"):
        for key, values in history[stage].items():
            tag = f"{stage}/val/{key[4:]}" if key.startswith("val_") else f"{stage}/epoch/{key}"
            assert [v for _, v in s[tag]] == pytest.approx(values, rel=1e-6), tag
            assert [e for e, _ in s[tag]] == list(range(1, len(values) + 1))
    # per optimiser step: the losses, steps counting up; the VQ-VAE's batch codebook use
    steps = [st for st, _ in s["vqvae/train/loss"]]
    assert steps == list(range(1, len(steps) + 1)) and len(steps) >= 2
    assert [st for st, _ in s["vqvae/codebook/batch_perplexity"]] == steps
    assert all(1.0 <= v <= 8.0 for _, v in s["vqvae/codebook/batch_perplexity"])
    assert all(1 <= v <= 8 for _, v in s["vqvae/codebook/batch_used"])
    assert "motion/train/loss" in s and "planner/train/loss" in s
    # after the stage: codebook usage over the whole training and validation sets, as config.json has it
    usage = json.loads((logged / "config.json").read_text())["stage_info"]["vqvae"]["codebook_usage"]
    assert s["vqvae/codebook/perplexity"][-1][1] == pytest.approx(usage["perplexity"], rel=1e-6)
    assert s["vqvae/codebook/used_fraction"][-1][1] == pytest.approx(usage["used_fraction"], rel=1e-6)
    assert "vqvae/codebook/val_perplexity" in s


def test_a_bad_override_is_refused_before_training(tmp_path, capsys):
    (tmp_path / "p.yaml").write_text(SMALL)
    rc = main(["train", "--config", str(tmp_path / "p.yaml"), "--data", str(tmp_path / "none"), "--out",
               str(tmp_path / "o"), "--set", "vqvae.codebook_size=1"])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("--set vqvae.codebook_size=1: vqvae.codebook_size: ") and "greater than or equal" in err
    assert not (tmp_path / "o").exists()
