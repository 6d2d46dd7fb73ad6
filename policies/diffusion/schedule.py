"""The forward (noising) process: beta schedule, cumulative alphas, q(x_t | x_0), the training targets."""

from __future__ import annotations

import math
from typing import Literal

import torch

__all__ = ["NoiseSchedule"]


def _betas(steps: int, kind: str) -> torch.Tensor:
    if kind == "linear":
        return torch.linspace(1e-4, 0.02, steps, dtype=torch.float64)
    if kind == "squaredcos_cap_v2":  # Nichol & Dhariwal 2021, as in Diffusion Policy
        def alpha_bar(t: float) -> float:
            return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
        return torch.tensor([min(1 - alpha_bar((i + 1) / steps) / alpha_bar(i / steps), 0.999)
                             for i in range(steps)], dtype=torch.float64)
    raise ValueError(f"unknown beta schedule '{kind}'")


class NoiseSchedule:
    """Discrete DDPM schedule with ``steps`` steps; tensors kept in float64, cast at use."""

    def __init__(self, steps: int = 100, kind: Literal["squaredcos_cap_v2", "linear"] = "squaredcos_cap_v2") -> None:
        if steps < 2:
            raise ValueError("a noise schedule needs at least 2 steps")
        self.steps = steps
        self.kind = kind
        self.betas = _betas(steps, kind)
        self.alphas = 1.0 - self.betas
        self.alphas_cumprod = torch.cumprod(self.alphas, dim=0)

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """x_t = sqrt(abar_t) x_0 + sqrt(1 - abar_t) eps, with t (B,) integer steps in [0, steps)."""
        abar = self.alphas_cumprod.to(x0.device)[t].to(x0.dtype)
        shape = (-1,) + (1,) * (x0.ndim - 1)
        return abar.sqrt().view(shape) * x0 + (1 - abar).sqrt().view(shape) * noise

    def sample_steps(self, batch: int, generator: torch.Generator | None = None,
                     device: torch.device | str = "cpu") -> torch.Tensor:
        return torch.randint(0, self.steps, (batch,), generator=generator, device=device)
