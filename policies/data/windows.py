"""Training samples cut from episodes, all normalised and held as tensors (fast batching, no per-item Python).

- ``WindowSet``: windows tau = (a_i, f_i), i = s .. s+L-1 (L = H for the VQ-VAE, L = W*H for pi_motion
  sequences), with the fast inputs (F_i, q_i, qdot_i) of the same rows.
- ``SlowContexts``: one sample per planner step k at control row i_k: the newest frame of each camera, the
  joint and force history of the T_h rows up to i_k, and the starts of the future skill windows i_k + j H
  whose latents are the planner's targets.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from dpaftg_ctrl.policies.data.episodes import DatasetSpec, EpisodeArrays
from dpaftg_ctrl.policies.data.normalizer import NormalizerSet

__all__ = ["SlowContexts", "WindowSet", "build_slow_contexts", "build_windows", "history_rows",
           "normalised_rows"]


def normalised_rows(ep: EpisodeArrays, norms: NormalizerSet) -> dict[str, np.ndarray]:
    """The episode's control rows in normalised units (float32): act = [action, gripper], F, q, qd."""
    act = np.concatenate([norms["action"].normalize(ep.action), norms["gripper"].normalize(ep.gripper)], axis=1)
    return {"act": act.astype(np.float32), "force": norms["wrench"].normalize(ep.wrench).astype(np.float32),
            "q": norms["q"].normalize(ep.q).astype(np.float32), "qd": norms["qd"].normalize(ep.qd).astype(np.float32)}


@dataclass
class WindowSet:
    act: torch.Tensor  # (N, L, A + G)
    force: torch.Tensor  # (N, L, 6 S)
    q: torch.Tensor  # (N, L, A)
    qd: torch.Tensor  # (N, L, A)
    episode: torch.Tensor  # (N,)
    start: torch.Tensor  # (N,)

    def __len__(self) -> int:
        return int(self.act.shape[0])

    @property
    def length(self) -> int:
        return int(self.act.shape[1])


def build_windows(episodes: Sequence[EpisodeArrays], norms: NormalizerSet, length: int, stride: int) -> WindowSet:
    parts: dict[str, list[np.ndarray]] = {"act": [], "force": [], "q": [], "qd": []}
    ep_idx: list[np.ndarray] = []
    starts: list[np.ndarray] = []
    for e, ep in enumerate(episodes):
        n = len(ep)
        if n < length:
            continue
        rows = normalised_rows(ep, norms)
        s = np.arange(0, n - length + 1, stride)
        idx = s[:, None] + np.arange(length)[None, :]
        for key, chunks in parts.items():
            chunks.append(rows[key][idx])
        ep_idx.append(np.full(len(s), e))
        starts.append(s)
    if not starts:
        raise ValueError(f"no episode is as long as one window ({length} control steps)")
    cat = {k: torch.from_numpy(np.concatenate(v)) for k, v in parts.items()}
    return WindowSet(cat["act"], cat["force"], cat["q"], cat["qd"],
                     torch.from_numpy(np.concatenate(ep_idx)), torch.from_numpy(np.concatenate(starts)))


def history_rows(i: int, steps: int, stride: int = 1) -> np.ndarray:
    """``steps`` rows ending at i, every ``stride``-th, oldest first; those before the episode start are row 0
    (the runtime's ``SensorHistory.window`` pads the same way)."""
    return np.clip(i - stride * np.arange(steps - 1, -1, -1), 0, None)


@dataclass
class SlowContexts:
    images: torch.Tensor  # (N, C, 3, h, w) uint8 (C = 0: no cameras)
    force_hist: torch.Tensor  # (N, T_h, 6 S)
    q_hist: torch.Tensor  # (N, T_h, A)
    episode: torch.Tensor  # (N,)
    row: torch.Tensor  # (N,) control row i_k of the observation
    target_starts: torch.Tensor  # (N, latent_horizon) starts of the future skill windows

    def __len__(self) -> int:
        return int(self.row.shape[0])


def slow_rows(ep: EpisodeArrays, spec: DatasetSpec, horizon: int) -> list[int]:
    """Control rows of the planner steps: at each camera frame (all cameras seen), else every planner period."""
    n = len(ep)
    if spec.camera_order:
        cam0 = spec.camera_order[0]
        rows = np.searchsorted(ep.t, ep.frames_t[cam0] + 1e-9, side="right") - 1
        firsts = [ep.frames_t[c][0] if len(ep.frames_t[c]) else np.inf for c in spec.camera_order]
        first_all = max(firsts)
        cand = sorted({int(r) for r in rows if r >= 0 and ep.t[r] + 1e-9 >= first_all})
    else:
        step = max(1, round(spec.control_hz / spec.planner_hz))
        cand = list(range(0, n, step))
    return [i for i in cand if i + horizon <= n]


def build_slow_contexts(episodes: Sequence[EpisodeArrays], spec: DatasetSpec, norms: NormalizerSet, *,
                        horizon: int, history_steps: int, latent_horizon: int, lead_steps: int = 0,
                        history_stride: int = 1) -> SlowContexts:
    """One sample per planner step; its targets are the skill windows from ``lead_steps`` rows after it on.

    ``lead_steps`` is the planner's latency in control steps: a plan made from the observation at row i
    reaches the motion policy at i + lead, so it should carry the skill of the window starting there.
    """
    imgs: list[np.ndarray] = []
    fh: list[np.ndarray] = []
    qh: list[np.ndarray] = []
    ep_idx: list[int] = []
    rows_out: list[int] = []
    targets: list[np.ndarray] = []
    for e, ep in enumerate(episodes):
        rows = normalised_rows(ep, norms)
        n = len(ep)
        for i in slow_rows(ep, spec, horizon):
            hist = history_rows(i, history_steps, history_stride)
            fh.append(rows["force"][hist])
            qh.append(rows["q"][hist])
            if spec.camera_order:
                frames = []
                for cam in spec.camera_order:
                    j = int(np.searchsorted(ep.frames_t[cam], ep.t[i] + 1e-9, side="right")) - 1
                    frames.append(ep.frames[cam][j].transpose(2, 0, 1))
                imgs.append(np.stack(frames))
            ep_idx.append(e)
            rows_out.append(i)
            targets.append(np.minimum(i + lead_steps + horizon * np.arange(latent_horizon), n - horizon))
    if not rows_out:
        raise ValueError("no planner step with a full skill window (episodes too short?)")
    n_s = len(rows_out)
    images = (torch.from_numpy(np.stack(imgs)) if imgs else torch.zeros((n_s, 0, 3, 1, 1), dtype=torch.uint8))
    return SlowContexts(images, torch.from_numpy(np.stack(fh)), torch.from_numpy(np.stack(qh)),
                        torch.tensor(ep_idx), torch.tensor(rows_out), torch.from_numpy(np.stack(targets)))
