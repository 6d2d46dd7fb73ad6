"""pi_motion: the force-reactive GRU (paper Sec. "Low-Level Motion Generation Policy").

h_t = GRU([z_k, F_t, q_t, qdot_t], h_{t-1}),  a_t = MLP(h_t)

Built from the VQ-VAE decoder: the GRU's z input columns, its hidden weights and biases, the initial-state
layer and the action head are copied; the new input columns for (F_t, q_t, qdot_t) start at zero, so right
after the transfer it reproduces the decoder exactly; the force head is dropped. Fine-tuning adds Gaussian
noise to the fast inputs in training mode only (``noise_std``) and supervises clean expert actions.

``MotionStepper`` runs the same math one tick at a time in numpy (float64) with the z-dependent part of the
input gates computed once per plan, for a per-tick cost of tens of microseconds.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from dpaftg_ctrl.policies.nets.mlp import mlp
from dpaftg_ctrl.policies.vqvae import GruDecoder

__all__ = ["MotionPolicyNet", "MotionStepper"]


class MotionPolicyNet(nn.Module):
    def __init__(self, latent_dim: int, fast_dim: int, hidden: int, action_dim: int, head_hidden: int, *,
                 noise_std: Sequence[float] | None = None) -> None:
        super().__init__()
        self.latent_dim, self.fast_dim = latent_dim, fast_dim
        self.init_hidden = nn.Linear(latent_dim, hidden)
        self.gru = nn.GRU(latent_dim + fast_dim, hidden, batch_first=True)
        self.action_head = mlp(hidden, head_hidden, action_dim)
        std = torch.zeros(fast_dim) if noise_std is None else torch.as_tensor(noise_std, dtype=torch.float32)
        if std.shape != (fast_dim,):
            raise ValueError(f"noise_std: expected {fast_dim} values, got {tuple(std.shape)}")
        self.register_buffer("noise_std", std, persistent=False)

    @classmethod
    def from_decoder(cls, decoder: GruDecoder, fast_dim: int, noise_std: Sequence[float] | None = None
                     ) -> MotionPolicyNet:
        """Weight transfer: z columns, hidden weights, biases, h_0 layer and action head copied; new columns 0."""
        gru = decoder.gru
        head_hidden = decoder.action_head[0].out_features
        net = cls(gru.input_size, fast_dim, gru.hidden_size, decoder.action_head[-1].out_features, head_hidden,
                  noise_std=noise_std)
        net.transfer_from(decoder)
        return net

    @torch.no_grad()
    def transfer_from(self, decoder: GruDecoder) -> None:
        gru, z = decoder.gru, decoder.gru.input_size
        if (z, gru.hidden_size) != (self.latent_dim, self.gru.hidden_size):
            raise ValueError(f"decoder GRU ({z} -> {gru.hidden_size}) does not fit pi_motion "
                             f"({self.latent_dim} -> {self.gru.hidden_size})")
        self.gru.weight_ih_l0[:, :z].copy_(gru.weight_ih_l0)
        self.gru.weight_ih_l0[:, z:].zero_()
        self.gru.weight_hh_l0.copy_(gru.weight_hh_l0)
        self.gru.bias_ih_l0.copy_(gru.bias_ih_l0)
        self.gru.bias_hh_l0.copy_(gru.bias_hh_l0)
        self.init_hidden.load_state_dict(decoder.init_hidden.state_dict())
        self.action_head.load_state_dict(decoder.action_head.state_dict())

    def initial_state(self, z: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.init_hidden(z))

    def forward(self, z: torch.Tensor, fast: torch.Tensor, h0: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """z (B, L, D_z) per step, fast (B, L, fast_dim) -> actions (B, L, A'), final hidden (B, hidden).

        ``h0`` None starts from the initial state of the first step's latent (a fresh plan).
        """
        if self.training and self.fast_dim:
            fast = fast + torch.randn_like(fast) * self.noise_std
        h = self.initial_state(z[:, 0]) if h0 is None else h0
        out, h_last = self.gru(torch.cat([z, fast], dim=-1), h.unsqueeze(0))
        return self.action_head(out), h_last[0]


def _mish(x: np.ndarray) -> np.ndarray:
    return x * np.tanh(np.logaddexp(0.0, x))


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


class MotionStepper:
    """One-tick pi_motion in numpy with the weights of a ``MotionPolicyNet`` (normalised units in and out)."""

    def __init__(self, net: MotionPolicyNet) -> None:
        def arr(t: torch.Tensor) -> np.ndarray:
            return t.detach().cpu().double().numpy().copy()

        d = net.latent_dim
        w_ih = arr(net.gru.weight_ih_l0)
        self.w_z, self.w_fast = w_ih[:, :d], np.ascontiguousarray(w_ih[:, d:])
        self.b_ih, self.w_hh, self.b_hh = arr(net.gru.bias_ih_l0), arr(net.gru.weight_hh_l0), arr(net.gru.bias_hh_l0)
        self.w_init, self.b_init = arr(net.init_hidden.weight), arr(net.init_hidden.bias)
        self.head = [(arr(m.weight), arr(m.bias)) for m in net.action_head if isinstance(m, nn.Linear)]
        self.hidden = net.gru.hidden_size
        self.fast_dim = net.fast_dim
        self._gi_z = np.zeros(3 * self.hidden)
        self.h = np.zeros(self.hidden)

    def start_plan(self, z: np.ndarray, reset_hidden: bool) -> None:
        """New latent: precompute its input-gate part; restart the hidden state from it if asked."""
        z = np.asarray(z, dtype=np.float64)
        self._gi_z = self.w_z @ z + self.b_ih
        if reset_hidden:
            self.h = np.tanh(self.w_init @ z + self.b_init)

    def step(self, fast: np.ndarray) -> np.ndarray:
        n = self.hidden
        gi = self._gi_z + self.w_fast @ fast if self.fast_dim else self._gi_z
        gh = self.w_hh @ self.h + self.b_hh
        r = _sigmoid(gi[:n] + gh[:n])
        u = _sigmoid(gi[n:2 * n] + gh[n:2 * n])
        c = np.tanh(gi[2 * n:] + r * gh[2 * n:])
        self.h = (1.0 - u) * c + u * self.h
        x = self.h
        for i, (w, b) in enumerate(self.head):
            x = w @ x + b
            if i < len(self.head) - 1:
                x = _mish(x)
        return x
