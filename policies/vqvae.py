"""The VQ-VAE skill codebook (paper Sec. "Learning the Latent Primitive Space").

encoder E(tau) -> z_e; nearest code z_q = e_k; a GRU decoder from z_q with an action head and an auxiliary
force head. Loss (paper Eq. L_VQ):

    L = L_rec(a, a_hat) + lambda L_rec(f, f_hat) + ||sg[z_e] - e_k||^2 + beta ||z_e - sg[e_k]||^2

with straight-through gradients from z_q to z_e. With ``codebook_update: ema`` the codebook term is replaced
by exponential-moving-average updates of the codes (van den Oord et al. 2017, appendix), which converge more
reliably; it is still reported. k-means initialisation and dead-code restarts keep the codebook in use.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from dpaftg_ctrl.policies.nets.mlp import mlp

__all__ = ["VQVAE", "Codebook", "GruDecoder", "WindowEncoder", "codebook_usage", "kmeans"]


class WindowEncoder(nn.Module):
    """(B, H, C) normalised (action, force) window -> (B, D_z)."""

    def __init__(self, in_dim: int, horizon: int, latent_dim: int, channels: int = 64) -> None:
        super().__init__()
        self.conv = nn.Sequential(nn.Conv1d(in_dim, channels, 3, padding=1), nn.Mish(),
                                  nn.Conv1d(channels, channels, 3, stride=2, padding=1), nn.Mish())
        reduced = math.ceil(horizon / 2)
        self.proj = nn.Sequential(nn.Flatten(), nn.Linear(channels * reduced, 2 * channels), nn.Mish(),
                                  nn.Linear(2 * channels, latent_dim))

    def forward(self, window: torch.Tensor) -> torch.Tensor:
        return self.proj(self.conv(window.transpose(1, 2)))


def kmeans(x: torch.Tensor, k: int, iters: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """k-means++ seeding then Lloyd iterations; empty clusters re-seeded from the farthest points."""
    n = x.shape[0]
    if n < k:
        raise ValueError(f"k-means: {n} points for {k} clusters")
    idx = torch.randint(0, n, (1,), generator=generator)
    centres = [x[idx[0]]]
    d2 = ((x - centres[0]) ** 2).sum(1)
    for _ in range(1, k):
        p = d2 / d2.sum() if d2.sum() > 0 else torch.full_like(d2, 1.0 / n)
        j = torch.multinomial(p, 1, generator=generator)[0]
        centres.append(x[j])
        d2 = torch.minimum(d2, ((x - x[j]) ** 2).sum(1))
    c = torch.stack(centres)
    for _ in range(iters):
        assign = torch.cdist(x, c).argmin(1)
        counts = torch.bincount(assign, minlength=k)
        sums = torch.zeros_like(c).index_add_(0, assign, x)
        empty = counts == 0
        c = torch.where(empty[:, None], c, sums / counts.clamp(min=1)[:, None])
        if empty.any():
            far = torch.cdist(x, c).min(1).values.topk(int(empty.sum())).indices
            c[empty] = x[far]
    return c


def _distributed() -> bool:
    return torch.distributed.is_available() and torch.distributed.is_initialized()


class Codebook(nn.Module):
    """K codes of dimension D. ``embed`` is trained by the loss or, with ``ema=True``, by EMA statistics."""

    def __init__(self, size: int, dim: int, *, ema: bool = True, decay: float = 0.95, eps: float = 1e-5) -> None:
        super().__init__()
        self.size, self.dim, self.ema, self.decay, self.eps = size, dim, ema, decay, eps
        self.embed = nn.Parameter(torch.randn(size, dim) / math.sqrt(dim), requires_grad=not ema)
        self.register_buffer("cluster_size", torch.ones(size))
        self.register_buffer("embed_sum", self.embed.detach().clone())
        self.register_buffer("initialized", torch.zeros((), dtype=torch.bool))

    def nearest(self, z: torch.Tensor) -> torch.Tensor:
        """Index of the nearest code (Euclidean) for each row of z (..., D)."""
        flat = z.reshape(-1, self.dim)
        d = (flat.pow(2).sum(1, keepdim=True) - 2 * flat @ self.embed.t() + self.embed.pow(2).sum(1)[None, :])
        return d.argmin(1).reshape(z.shape[:-1])

    def lookup(self, idx: torch.Tensor) -> torch.Tensor:
        return F.embedding(idx, self.embed)

    def snap(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        idx = self.nearest(z)
        return self.lookup(idx), idx

    @torch.no_grad()
    def init_from(self, z: torch.Tensor, iters: int, batch_size: int, generator: torch.Generator | None = None
                  ) -> None:
        """k-means initialisation on encoder outputs; EMA statistics scaled to one batch of ``batch_size``."""
        centres = kmeans(z.float(), self.size, iters, generator)
        if _distributed():
            torch.distributed.broadcast(centres, 0)
        counts = torch.bincount(torch.cdist(z.float(), centres).argmin(1), minlength=self.size).float()
        cs = (counts * batch_size / z.shape[0]).clamp(min=1.0)
        self.embed.data.copy_(centres)
        self.cluster_size.copy_(cs)
        self.embed_sum.copy_(centres * cs[:, None])
        self.initialized.fill_(True)

    @torch.no_grad()
    def ema_update(self, z: torch.Tensor, idx: torch.Tensor) -> None:
        flat, idx = z.reshape(-1, self.dim).float(), idx.reshape(-1)
        counts = torch.bincount(idx, minlength=self.size).float()
        sums = torch.zeros_like(self.embed_sum).index_add_(0, idx, flat)
        if _distributed():
            torch.distributed.all_reduce(counts)
            torch.distributed.all_reduce(sums)
            world = torch.distributed.get_world_size()
            counts, sums = counts / world, sums / world
        self.cluster_size.mul_(self.decay).add_(counts, alpha=1 - self.decay)
        self.embed_sum.mul_(self.decay).add_(sums, alpha=1 - self.decay)
        n = self.cluster_size.sum()
        smoothed = (self.cluster_size + self.eps) / (n + self.size * self.eps) * n
        self.embed.data.copy_(self.embed_sum / smoothed[:, None])

    @torch.no_grad()
    def restart_dead(self, z: torch.Tensor, threshold: float, generator: torch.Generator | None = None) -> int:
        """Move codes used less than ``threshold`` (EMA count per batch) onto random encoder outputs."""
        dead = (self.cluster_size < threshold).nonzero().flatten()
        if dead.numel() == 0:
            return 0
        flat = z.reshape(-1, self.dim).float()
        pick = torch.randint(0, flat.shape[0], (dead.numel(),), generator=generator, device=flat.device)
        new = flat[pick] + 0.01 * flat.std(0, keepdim=True) * torch.randn(
            (dead.numel(), self.dim), generator=generator, device=flat.device)
        if _distributed():
            torch.distributed.broadcast(new, 0)
        self.embed.data[dead] = new
        self.cluster_size[dead] = max(threshold, 1.0)
        self.embed_sum[dead] = new * self.cluster_size[dead][:, None]
        return int(dead.numel())


class GruDecoder(nn.Module):
    """z (B, D_z) -> actions (B, H, A') and forces (B, H, F). h_0 = tanh(W z + b); the GRU reads z every step.

    The same math runs one tick at a time in pi_motion (``MotionPolicy``), whose GRU starts as this one.
    """

    def __init__(self, latent_dim: int, hidden: int, action_dim: int, force_dim: int, head_hidden: int) -> None:
        super().__init__()
        self.init_hidden = nn.Linear(latent_dim, hidden)
        self.gru = nn.GRU(latent_dim, hidden, batch_first=True)
        self.action_head = mlp(hidden, head_hidden, action_dim)
        self.force_head = mlp(hidden, head_hidden, force_dim)

    def forward(self, z: torch.Tensor, steps: int) -> tuple[torch.Tensor, torch.Tensor]:
        h0 = torch.tanh(self.init_hidden(z)).unsqueeze(0)
        out, _ = self.gru(z.unsqueeze(1).expand(-1, steps, -1), h0)
        return self.action_head(out), self.force_head(out)


class VQVAE(nn.Module):
    def __init__(self, action_dim: int, force_dim: int, horizon: int, *, codebook_size: int, latent_dim: int,
                 encoder_channels: int, hidden_dim: int, head_hidden: int, ema: bool, ema_decay: float,
                 quantize: bool = True) -> None:
        super().__init__()
        self.action_dim, self.force_dim, self.horizon, self.quantize = action_dim, force_dim, horizon, quantize
        self.encoder = WindowEncoder(action_dim + force_dim, horizon, latent_dim, encoder_channels)
        self.codebook = Codebook(codebook_size, latent_dim, ema=ema, decay=ema_decay)
        self.decoder = GruDecoder(latent_dim, hidden_dim, action_dim, force_dim, head_hidden)

    @property
    def latent_dim(self) -> int:
        return self.codebook.dim

    def encode(self, act: torch.Tensor, force: torch.Tensor) -> torch.Tensor:
        return self.encoder(torch.cat([act, force], dim=-1))

    @torch.no_grad()
    def latents(self, act: torch.Tensor, force: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The latent the controller receives for each window (snapped code, or z_e without VQ) and its index."""
        z_e = self.encode(act, force)
        if not self.quantize:
            return z_e, torch.full(z_e.shape[:1], -1, dtype=torch.long, device=z_e.device)
        z_q, idx = self.codebook.snap(z_e)
        return z_q, idx

    def forward(self, act: torch.Tensor, force: torch.Tensor, *, force_weight: float, commitment: float,
                drift_weight: float = 0.0) -> dict[str, torch.Tensor]:
        """The loss terms of a batch of windows; ``drift_weight``: weight of the error in each window's mean
        action (where the skill takes the arm), beside the per-step reconstruction."""
        z_e = self.encode(act, force)
        if self.quantize:
            z_q, idx = self.codebook.snap(z_e)
            codebook_loss = F.mse_loss(z_q, z_e.detach())
            commit_loss = F.mse_loss(z_e, z_q.detach())
            z_dec = z_e + (z_q - z_e).detach()  # straight-through
            if self.training and self.codebook.ema:
                self.codebook.ema_update(z_e.detach(), idx)
        else:
            idx = torch.full(z_e.shape[:1], -1, dtype=torch.long, device=z_e.device)
            codebook_loss = commit_loss = z_e.new_zeros(())
            z_dec = z_e
        a_hat, f_hat = self.decoder(z_dec, act.shape[1])
        rec_a = F.mse_loss(a_hat, act)
        rec_f = F.mse_loss(f_hat, force) if self.force_dim else z_e.new_zeros(())
        loss = rec_a + force_weight * rec_f + commitment * commit_loss
        if self.quantize and not self.codebook.ema:
            loss = loss + codebook_loss
        out = {"rec_action": rec_a.detach(), "rec_force": rec_f.detach(), "codebook": codebook_loss.detach(),
               "commitment": commit_loss.detach(), "z_e": z_e.detach(), "indices": idx}
        if drift_weight > 0.0:
            drift = F.mse_loss(a_hat.mean(dim=1), act.mean(dim=1))
            loss = loss + drift_weight * drift
            out["drift"] = drift.detach()
        return {"loss": loss, **out}


@torch.no_grad()
def codebook_usage(model: VQVAE, act: torch.Tensor, force: torch.Tensor, batch_size: int = 4096
                   ) -> dict[str, float | list[int]]:
    """Code counts over a whole dataset (not per batch): used fraction and perplexity."""
    k = model.codebook.size
    if not model.quantize:
        return {"used": 0, "size": k, "used_fraction": 0.0, "perplexity": 0.0, "counts": [0] * k}
    counts = torch.zeros(k, dtype=torch.long)
    device = next(model.parameters()).device
    for s in range(0, act.shape[0], batch_size):
        _, idx = model.latents(act[s:s + batch_size].to(device), force[s:s + batch_size].to(device))
        counts += torch.bincount(idx.cpu(), minlength=k)
    p = counts.double() / counts.sum().clamp(min=1)
    entropy = float(-(p[p > 0] * p[p > 0].log()).sum())
    return {"used": int((counts > 0).sum()), "size": k, "used_fraction": float((counts > 0).double().mean()),
            "perplexity": math.exp(entropy), "counts": counts.tolist()}
