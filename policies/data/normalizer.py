"""Per-dimension affine normalisers, fitted on the training split and stored (as JSON) with the checkpoint."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

__all__ = ["Normalizer", "NormalizerSet", "fit_normalizers"]

MIN_STD = 1e-3  # a constant dimension (e.g. an idle gripper) maps to 0 instead of blowing up


@dataclass(frozen=True)
class Normalizer:
    """x_norm = (x - mean) / std, per dimension."""

    mean: np.ndarray
    std: np.ndarray

    def __post_init__(self) -> None:
        mean = np.asarray(self.mean, dtype=np.float64).reshape(-1)
        std = np.asarray(self.std, dtype=np.float64).reshape(-1)
        if mean.shape != std.shape:
            raise ValueError(f"Normalizer: mean {mean.shape} and std {std.shape} differ")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std)) and np.all(std > 0)):
            raise ValueError("Normalizer: mean and std must be finite and std > 0")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "std", std)

    @property
    def dim(self) -> int:
        return int(self.mean.shape[0])

    @classmethod
    def fit(cls, data: np.ndarray) -> Normalizer:
        data = np.asarray(data, dtype=np.float64).reshape(-1, np.asarray(data).shape[-1])
        if data.shape[0] == 0:
            raise ValueError("Normalizer.fit: no data")
        return cls(data.mean(axis=0), np.maximum(data.std(axis=0), MIN_STD))

    @classmethod
    def identity(cls, dim: int) -> Normalizer:
        return cls(np.zeros(dim), np.ones(dim))

    def normalize(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, dtype=np.float64) - self.mean) / self.std

    def denormalize(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, dtype=np.float64) * self.std + self.mean

    def torch_normalize(self, x: torch.Tensor) -> torch.Tensor:
        mean = torch.as_tensor(self.mean, dtype=x.dtype, device=x.device)
        return (x - mean) / torch.as_tensor(self.std, dtype=x.dtype, device=x.device)

    def torch_denormalize(self, x: torch.Tensor) -> torch.Tensor:
        mean = torch.as_tensor(self.mean, dtype=x.dtype, device=x.device)
        return x * torch.as_tensor(self.std, dtype=x.dtype, device=x.device) + mean

    def to_dict(self) -> dict[str, list[float]]:
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Normalizer:
        return cls(np.asarray(d["mean"]), np.asarray(d["std"]))


class NormalizerSet(dict[str, Normalizer]):
    """Named normalisers (action, gripper, wrench, q, qd, latent)."""

    def to_dict(self) -> dict[str, dict[str, list[float]]]:
        return {k: v.to_dict() for k, v in self.items()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> NormalizerSet:
        return cls({k: Normalizer.from_dict(v) for k, v in d.items()})

    def require(self, name: str, dim: int) -> Normalizer:
        if name not in self:
            raise KeyError(f"no normaliser '{name}' (have {sorted(self)})")
        norm = self[name]
        if norm.dim != dim:
            raise ValueError(f"normaliser '{name}' has {norm.dim} dimensions, the data {dim}")
        return norm


def fit_normalizers(episodes: Iterable[Any], fields: Iterable[str] = ("action", "gripper", "wrench", "q", "qd")
                    ) -> NormalizerSet:
    """Fit one normaliser per field over the concatenated rows of ``episodes`` (EpisodeArrays)."""
    episodes = list(episodes)
    if not episodes:
        raise ValueError("fit_normalizers: no episodes")
    return NormalizerSet({f: Normalizer.fit(np.concatenate([getattr(ep, f) for ep in episodes])) for f in fields})
