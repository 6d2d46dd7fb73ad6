"""The planner's U-Net for a one-latent plan, as a few numpy matrix products: the run-time inner loop.

With ``latent_horizon: 1`` (the default: only the first latent is ever used at 5 Hz) the U-Net sees a sequence
of length one, and every layer collapses: a zero-padded convolution reads only its centre tap, a strided one
too, a transposed convolution's first output (the only one the next crop keeps) reads the tap at its padding,
and a group norm over one time step normalises over the group's channels. What is left is an MLP of ~60
small products, but torch pays ~10 us of dispatch on each of its ~400 operators: 5-6 ms a denoising step on
this CPU, 20 of them a plan. Here one step costs well under a millisecond, and the FiLM terms of the step
embedding are computed once at load for every diffusion step.

``ConditionalUnet1D`` stays the reference (training uses it); ``tests/test_planner_fast_unet.py`` holds this
one equal to it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from dpaftg_ctrl.policies.diffusion.ddpm import EpsFn
from dpaftg_ctrl.policies.nets.film import Conv1dBlock, FilmResidualBlock1D
from dpaftg_ctrl.policies.nets.unet1d import ConditionalUnet1D

__all__ = ["SingleLatentUnet"]


def _mish(x: np.ndarray) -> np.ndarray:
    """x tanh(softplus(x)) with one exponential: tanh(log(1 + n)) = n (n + 2) / (n (n + 2) + 2), n = e^x
    (tanh and logaddexp were most of a denoising step). Above x = 20 the factor is 1 to float64's precision."""
    n = np.exp(np.minimum(x, 20.0))
    p = n * (n + 2.0)
    return x * p / (p + 2.0)


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().to("cpu", torch.float64).numpy().copy()


@dataclass
class _ConvBlock:
    """Conv1d (centre tap) -> GroupNorm -> Mish on one time step."""

    w: np.ndarray  # (c_in, c_out): x @ w
    b: np.ndarray
    groups: int
    gamma: np.ndarray
    beta: np.ndarray
    eps: float

    @classmethod
    def of(cls, block: Conv1dBlock) -> _ConvBlock:
        conv, norm = block.block[0], block.block[1]
        assert isinstance(conv, nn.Conv1d) and isinstance(norm, nn.GroupNorm)
        k = conv.kernel_size[0]
        if conv.padding[0] != k // 2:
            raise ValueError("the single-latent U-Net needs 'same' padding on its convolutions")
        return cls(_np(conv.weight[:, :, k // 2]).T, _np(conv.bias), norm.num_groups, _np(norm.weight),
                   _np(norm.bias), float(norm.eps))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        h = x @ self.w + self.b
        g = h.reshape(h.shape[0], self.groups, -1)
        d = g - g.sum(axis=2, keepdims=True) * (1.0 / g.shape[2])
        var = np.einsum("bgc,bgc->bg", d, d)[:, :, None] * (1.0 / g.shape[2])
        return _mish((d / np.sqrt(var + self.eps)).reshape(h.shape) * self.gamma + self.beta)


@dataclass
class _FilmBlock:
    block1: _ConvBlock
    block2: _ConvBlock
    w_step: np.ndarray  # FiLM rows of the step embedding: (steps, 2 c_out), Mish and bias included
    w_cond: np.ndarray  # (cond_dim, 2 c_out)
    residual: tuple[np.ndarray, np.ndarray] | None
    c_out: int

    @classmethod
    def of(cls, block: FilmResidualBlock1D, step_feats: np.ndarray) -> _FilmBlock:
        lin = block.film[1]
        assert isinstance(lin, nn.Linear)
        w, b = _np(lin.weight).T, _np(lin.bias)
        e = step_feats.shape[1]
        res = None
        if isinstance(block.residual, nn.Conv1d):
            res = (_np(block.residual.weight[:, :, 0]).T, _np(block.residual.bias))
        # Mish acts per element on [step embedding, condition], so the linear layer splits in two
        return cls(_ConvBlock.of(block.block1), _ConvBlock.of(block.block2), _mish(step_feats) @ w[:e] + b,
                   w[e:], res, block.c_out)

    def __call__(self, x: np.ndarray, step: int, cond_film: np.ndarray) -> np.ndarray:
        film = self.w_step[step] + cond_film
        out = self.block1(x)
        out = self.block2(film[:, :self.c_out] * out + film[:, self.c_out:])
        return out + (x if self.residual is None else x @ self.residual[0] + self.residual[1])


class SingleLatentUnet:
    """eps_theta(x (B, 1, D), step, cond (B, C)) of a ``ConditionalUnet1D``, in float64 numpy.

    ``prepare(cond)`` once per plan (the condition's FiLM terms of every block), then ``eps(x, step)`` per
    denoising step."""

    def __init__(self, unet: ConditionalUnet1D, steps: int) -> None:
        with torch.no_grad():
            emb = unet.step_embed(torch.arange(steps))
        feats = _np(emb)
        self.down: list[tuple[_FilmBlock, _FilmBlock, tuple[np.ndarray, np.ndarray] | None]] = []
        for res1, res2, down in unet.down:
            pool = None
            if isinstance(down, nn.Conv1d):
                k, pad = down.kernel_size[0], down.padding[0]
                pool = (_np(down.weight[:, :, pad]).T, _np(down.bias))  # output 0 reads input 0 at tap `pad`
                if pad >= k:
                    raise ValueError("unexpected down-sampling convolution")
            self.down.append((_FilmBlock.of(res1, feats), _FilmBlock.of(res2, feats), pool))
        self.mid = [_FilmBlock.of(b, feats) for b in unet.mid]
        self.up: list[tuple[_FilmBlock, _FilmBlock, tuple[np.ndarray, np.ndarray] | None]] = []
        for res1, res2, up in unet.up:
            lift = None
            if isinstance(up, nn.ConvTranspose1d):
                pad = up.padding[0]  # output 0 of a length-1 input reads tap `pad`; the crop keeps only it
                lift = (_np(up.weight[:, :, pad]), _np(up.bias))
            self.up.append((_FilmBlock.of(res1, feats), _FilmBlock.of(res2, feats), lift))
        final_block, final_conv = unet.final[0], unet.final[1]
        assert isinstance(final_block, Conv1dBlock) and isinstance(final_conv, nn.Conv1d)
        self.final = _ConvBlock.of(final_block)
        self.out = (_np(final_conv.weight[:, :, 0]).T, _np(final_conv.bias))
        self.blocks = [b for d in self.down for b in d[:2]] + self.mid + [b for u in self.up for b in u[:2]]
        self.steps = steps
        self._cond_film: list[np.ndarray] = []

    def prepare(self, cond: np.ndarray) -> None:
        m = _mish(np.asarray(cond, dtype=np.float64))
        self._cond_film = [m @ b.w_cond for b in self.blocks]

    def eps(self, x: np.ndarray, step: int) -> np.ndarray:
        """x: (B, D) -> (B, D)."""
        films = iter(self._cond_film)
        h = x
        skips = []
        for res1, res2, pool in self.down:
            h = res2(res1(h, step, next(films)), step, next(films))
            skips.append(h)
            if pool is not None:
                h = h @ pool[0] + pool[1]
        for block in self.mid:
            h = block(h, step, next(films))
        for res1, res2, lift in self.up:
            h = np.concatenate([h, skips.pop()], axis=1)
            h = res2(res1(h, step, next(films)), step, next(films))
            if lift is not None:
                h = h @ lift[0] + lift[1]
        return self.final(h) @ self.out[0] + self.out[1]

    def eps_fn(self) -> EpsFn:
        """The samplers take torch tensors; this wraps ``eps`` for them (after ``prepare``)."""

        def eps(x_t: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
            t = int(step.reshape(-1)[0])
            out = self.eps(x_t[:, 0].double().numpy(), t)
            return torch.from_numpy(out).to(x_t.dtype)[:, None]

        return eps


def max_abs_difference(unet: ConditionalUnet1D, fast: SingleLatentUnet, cond: torch.Tensor, x: torch.Tensor,
                       step: int) -> float:
    """|reference - fast| over one evaluation (for tests and a load-time self-check)."""
    with torch.no_grad():
        ref = unet(x, torch.full((x.shape[0],), step, dtype=torch.long), cond)[:, 0].double().numpy()
    fast.prepare(cond.double().numpy())
    return float(np.abs(ref - fast.eps(x[:, 0].double().numpy(), step)).max()) if math.isfinite(ref.sum()) \
        else math.inf
