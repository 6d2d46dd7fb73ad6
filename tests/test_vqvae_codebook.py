"""VQ-VAE skill codebook: mode separation on a 4-skill toy set, EMA updates, k-means, dead-code restart, usage."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from policy_toys import toy_config, write_toy_store

from dpaftg_ctrl.policies.data import build_windows, fit_normalizers, load_episodes
from dpaftg_ctrl.policies.training.pipeline import run_training
from dpaftg_ctrl.policies.vqvae import VQVAE, Codebook, codebook_usage, kmeans


def test_vqvae_separates_four_toy_skills_into_distinct_codes(tmp_path):
    modes = write_toy_store(tmp_path / "store", episodes=12, windows=10)
    cfg = toy_config()
    run_training(cfg, tmp_path / "store", tmp_path / "out", stages=("vqvae",), progress=False)
    from dpaftg_ctrl.policies.checkpoint import check_state, read_checkpoint
    from dpaftg_ctrl.policies.data.normalizer import NormalizerSet
    from dpaftg_ctrl.policies.model import DpaftgModel

    meta, tensors = read_checkpoint(tmp_path / "out", "dpaftg")
    spec, episodes = load_episodes(tmp_path / "store", image_size=(16, 16))
    model = DpaftgModel(cfg, spec)
    check_state(model, tensors, "test")
    ws = build_windows(episodes, NormalizerSet.from_dict(meta["normalizers"]), 12, 12)
    _, codes = model.vqvae.latents(ws.act, ws.force)
    labels = np.array([modes[e][s // 12] for e, s in zip(ws.episode.tolist(), ws.start.tolist(), strict=True)])
    codes = codes.numpy()
    majority = {m: np.bincount(codes[labels == m]).argmax() for m in range(4)}
    assert len(set(majority.values())) == 4, f"modes share codes: {majority}"
    for code in set(codes.tolist()):  # each used code holds (almost) one mode only
        share = np.bincount(labels[codes == code], minlength=4).max() / (codes == code).sum()
        assert share >= 0.95, (code, share)
    usage = meta["stage_info"]["vqvae"]["codebook_usage"]
    assert sum(usage["counts"]) == len(ws)  # counted over the whole dataset, not one batch
    assert usage["used"] >= 4


def test_kmeans_finds_separated_clusters():
    gen = torch.Generator().manual_seed(0)
    centres = torch.tensor([[5.0, 0.0], [-5.0, 0.0], [0.0, 5.0]])
    x = torch.cat([c + 0.1 * torch.randn(50, 2, generator=gen) for c in centres])
    found = kmeans(x, 3, 10, gen)
    dist = torch.cdist(centres, found).min(1).values
    assert torch.all(dist < 0.2)


def test_ema_update_moves_codes_to_the_means_of_their_assignments():
    cb = Codebook(2, 2, ema=True, decay=0.5)
    cb.embed.data = torch.tensor([[1.0, 0.0], [-1.0, 0.0]])
    cb.embed_sum.copy_(cb.embed.data.clone())
    cb.cluster_size.fill_(1.0)
    z = torch.tensor([[3.0, 1.0], [3.0, 1.0], [-2.0, -1.0]])
    for _ in range(30):
        cb.ema_update(z, cb.nearest(z))
    assert torch.allclose(cb.embed[0], torch.tensor([3.0, 1.0]), atol=1e-3)
    assert torch.allclose(cb.embed[1], torch.tensor([-2.0, -1.0]), atol=1e-3)


def test_dead_codes_restart_on_encoder_outputs():
    cb = Codebook(4, 2, ema=True)
    cb.cluster_size.copy_(torch.tensor([10.0, 0.001, 5.0, 0.0]))
    z = torch.full((16, 2), 7.0)
    n = cb.restart_dead(z, threshold=1.0, generator=torch.Generator().manual_seed(0))
    assert n == 2
    assert torch.allclose(cb.embed[1], torch.tensor([7.0, 7.0]), atol=0.1)
    assert torch.allclose(cb.embed[3], torch.tensor([7.0, 7.0]), atol=0.1)
    assert torch.all(cb.cluster_size >= 1.0)


def test_loss_terms_and_straight_through_gradient():
    vq = VQVAE(4, 6, 12, codebook_size=8, latent_dim=3, encoder_channels=8, hidden_dim=16, head_hidden=16,
               ema=False, ema_decay=0.9)
    act, force = torch.randn(5, 12, 4), torch.randn(5, 12, 6)
    out = vq(act, force, force_weight=0.5, commitment=0.25)
    expected = out["rec_action"] + 0.5 * out["rec_force"] + out["codebook"] + 0.25 * out["commitment"]
    assert torch.allclose(out["loss"], expected)
    out["loss"].backward()
    assert vq.encoder.proj[-1].weight.grad is not None and vq.encoder.proj[-1].weight.grad.abs().sum() > 0
    assert vq.codebook.embed.grad is not None and vq.codebook.embed.grad.abs().sum() > 0


def test_codebook_usage_on_a_continuous_latent_is_reported_empty():
    vq = VQVAE(2, 0, 4, codebook_size=4, latent_dim=2, encoder_channels=4, hidden_dim=8, head_hidden=8,
               ema=True, ema_decay=0.9, quantize=False)
    usage = codebook_usage(vq, torch.randn(3, 4, 2), torch.zeros(3, 4, 0))
    assert usage["used"] == 0


def test_normalizers_fit_training_split_only(tmp_path):
    write_toy_store(tmp_path / "s", episodes=3, windows=4)
    _, eps = load_episodes(tmp_path / "s")
    norms = fit_normalizers(eps[:2])
    rows = np.concatenate([e.action for e in eps[:2]])
    np.testing.assert_allclose(norms["action"].mean, rows.mean(0))
    with pytest.raises(ValueError, match="no episodes"):
        fit_normalizers([])


def test_only_successful_demonstrations_are_loaded_when_asked(tmp_path):
    write_toy_store(tmp_path / "s", episodes=4, windows=2, success=[True, False, True, False])
    _, every = load_episodes(tmp_path / "s")
    _, good = load_episodes(tmp_path / "s", successful_only=True)
    assert len(every) == 4
    assert [e.name for e in good] == [every[0].name, every[2].name]
    write_toy_store(tmp_path / "bad", episodes=2, windows=2, success=[False, False])
    with pytest.raises(ValueError, match="no successful episodes"):
        load_episodes(tmp_path / "bad", successful_only=True)


def test_demonstrations_under_the_press_count_as_disturbed(tmp_path):
    write_toy_store(tmp_path / "s", episodes=3, windows=2, disturbed=[True, False, False],
                    pressed=[False, True, False])
    _, eps = load_episodes(tmp_path / "s")
    assert [e.disturbed for e in eps] == [True, True, False]


def test_disturbed_demonstrations_train_the_planner_only(tmp_path):
    """The skills (VQ-VAE, pi_motion, and the normalisers they share) come from undisturbed demonstrations;
    DART-style ones reach the planner's training set only (data.disturbed_for: [planner])."""
    flags = [False, True] * 4
    write_toy_store(tmp_path / "s", episodes=8, windows=4, disturbed=flags)
    _, eps = load_episodes(tmp_path / "s")
    assert [e.disturbed for e in eps] == flags
    cfg = toy_config()
    cfg = cfg.model_copy(update={"data": cfg.data.model_copy(update={"val_fraction": 0.0})})
    meta = run_training(cfg, tmp_path / "s", tmp_path / "out", stages=("vqvae",), progress=False)
    from dpaftg_ctrl.policies.data.normalizer import NormalizerSet

    norms = NormalizerSet.from_dict(meta["normalizers"])
    clean = np.concatenate([e.action for e in eps if not e.disturbed])
    every = np.concatenate([e.action for e in eps])
    np.testing.assert_allclose(norms["action"].mean, clean.mean(0))
    assert not np.allclose(norms["action"].mean, every.mean(0))
    assert meta["stage_info"]["vqvae"]["codebook_usage"]["counts"] and sum(
        meta["stage_info"]["vqvae"]["codebook_usage"]["counts"]) == len(build_windows(
            [e for e in eps if not e.disturbed], norms, 12, 12))


def test_drift_weight_adds_the_error_of_each_windows_mean_action():
    torch.manual_seed(0)
    vq = VQVAE(2, 1, 12, codebook_size=4, latent_dim=3, encoder_channels=8, hidden_dim=8, head_hidden=8,
               ema=False, ema_decay=0.9)
    t = torch.arange(12, dtype=torch.float32)
    act = (0.3 + torch.sin(2 * torch.pi * t / 5))[None, :, None].repeat(5, 1, 2)  # a drift under a stroke
    force = torch.zeros(5, 12, 1)
    plain = vq(act, force, force_weight=0.5, commitment=0.25)
    weighted = vq(act, force, force_weight=0.5, commitment=0.25, drift_weight=10.0)
    assert "drift" not in plain
    a_hat, _ = vq.decoder(vq.codebook.snap(vq.encode(act, force))[0], 12)
    expected = torch.nn.functional.mse_loss(a_hat.mean(1), act.mean(1))
    assert torch.allclose(weighted["drift"], expected)
    assert torch.allclose(weighted["loss"], plain["loss"] + 10.0 * expected)
    assert torch.allclose(weighted["rec_action"], plain["rec_action"])
