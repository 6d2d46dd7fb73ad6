"""Synthetic episodes for the learning-stack tests: a 4-skill toy task recorded with the real EpisodeWriter."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dpaftg_ctrl.policies.config import DpaftgConfig, parse_policy_config
from dpaftg_ctrl.recording import EpisodeStore

H = 12
DOF = 3


def skill_window(mode: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(H, DOF) joint velocities and (H, 6) wrench of one of four distinct skills, with a little noise."""
    s = np.arange(H) / H
    act = np.zeros((H, DOF))
    wrench = np.zeros((H, 6))
    if mode == 0:  # oscillate joint 0, light contact
        act[:, 0] = 0.5 * np.sin(2 * np.pi * 2 * s)
        wrench[:, 2] = 5.0
    elif mode == 1:  # steady push on joint 1, strong contact
        act[:, 1] = -0.4
        wrench[:, 2] = 20.0
    elif mode == 2:  # ramp on joint 2, free space
        act[:, 2] = 0.6 * s
    else:  # fast oscillation of joint 1, lateral force
        act[:, 1] = 0.4 * np.sin(2 * np.pi * 3 * s)
        wrench[:, 0] = 8.0
    return act + 0.01 * rng.standard_normal(act.shape), wrench + 0.1 * rng.standard_normal(wrench.shape)


def write_toy_store(path: Path, episodes: int = 6, windows: int = 10, seed: int = 0, camera: bool = False, *,
                    success: list[bool] | None = None, disturbed: list[bool] | None = None,
                    pressed: list[bool] | None = None, grip_force: list[float | None] | None = None
                    ) -> list[list[int]]:
    """Episodes of ``windows`` skills each (aligned to H); returns the mode sequence of each episode.
    ``success``: per episode, the ``metrics.success`` the episode is closed with (none written by default);
    ``disturbed``: per episode, whether it is marked as recorded under a command disturbance (``pressed``: under
    the chisel press, `dpaftg collect --press`); ``grip_force``:
    per episode, the ``gripper_force`` attr the recorder writes (None: not recorded)."""
    rng = np.random.default_rng(seed)
    store = EpisodeStore(path, mode="w")
    modes_all = []
    for n in range(episodes):
        attrs = {"robot_order": ["arm"], "dofs": [DOF], "force_sensor_order": ["ft"], "camera_order":
                 ["cam"] if camera else [], "control_hz": 60.0, "planner_hz": 5.0, "gripper_order": ["grip"],
                 "command_disturbance_std": 0.004 if disturbed and disturbed[n] else 0.0}
        if pressed and pressed[n]:
            attrs["press_disturbance_std"] = 0.003
        w = store.create_episode(attrs)
        modes = [int(m) for m in rng.integers(0, 4, windows)]
        q = np.zeros(DOF)
        t = 0.0
        for k, m in enumerate(modes):
            act, wrench = skill_window(m, rng)
            if camera:
                img = np.full((16, 16, 3), 60 * m, dtype=np.uint8)
                w.append("camera/cam", t, color=img)
            for i in range(H):
                w.append("control", t, action=act[i], command=act[i], gripper_cmd=np.array([0.04 + 0.001 * m]),
                         q=q.copy(), qd=act[i], wrench=wrench[i], phase=m, skill=-1)
                q = q + act[i] / 60.0
                t = (k * H + i + 1) / 60.0
        extra: dict = {}
        if success is not None:
            extra["metrics"] = {"success": success[n]}
        if grip_force is not None and grip_force[n] is not None:
            extra["gripper_force"] = {"grip": grip_force[n]}
        w.close(**extra)
        modes_all.append(modes)
    return modes_all


def toy_config(**overrides: object) -> DpaftgConfig:
    text = """
data: {horizon: 12, history_steps: 12, window_stride: 12, val_fraction: 0.0, image_size: [16, 16]}
vqvae: {codebook_size: 8, latent_dim: 4, encoder_channels: 16, hidden_dim: 32, head_hidden: 32,
        train: {epochs: 60, batch_size: 32, lr: 0.003}}
planner: {unet_channels: [32, 64], step_embed_dim: 16, image_feature_dim: 8, force_feature_dim: 8,
          force_channels: 8, train_steps: 50, ddim_steps: 5, train: {epochs: 5, batch_size: 32, lr: 0.001}}
motion: {train: {epochs: 5, batch_size: 32, lr: 0.001}}
"""
    cfg = parse_policy_config(text)
    return cfg.model_validate({**cfg.model_dump(), **overrides}) if overrides else cfg
