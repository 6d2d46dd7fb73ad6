"""What every baseline shares at run time: observations into normalised network inputs, network outputs into
a safe ``Action``, the checkpoint header, the chunk cursor.

Dimensions come from the checkpoint's ``DatasetSpec`` (robots, dofs, force sensors, grippers, cameras) and
the cell config (gripper widths), never from constants. Non-finite inputs and outputs are refused with a
``ValueError`` (the runtime turns it into a POLICY_ERROR and stops safely); nothing non-finite leaves here.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import ValidationError

from dpaftg_ctrl.policies.baselines.config import BaselineConfig, config_from_dict
from dpaftg_ctrl.policies.checkpoint import CheckpointError, check_state, read_checkpoint, validation_message
from dpaftg_ctrl.policies.data.episodes import DatasetSpec, resize_images
from dpaftg_ctrl.policies.data.normalizer import NormalizerSet
from dpaftg_ctrl.policies.data.windows import history_rows
from dpaftg_ctrl.types import Action, FastObservation, SlowObservation

__all__ = ["IoAdapter", "chunk_index", "load_header"]


def load_header(checkpoint: str | Path | None, policies: Iterable[str], device: str | torch.device = "cpu"
                ) -> tuple[BaselineConfig, DatasetSpec, NormalizerSet, dict[str, Any], dict[str, torch.Tensor]]:
    """Read a baseline checkpoint of one of ``policies``: its config, dataset spec, normalisers, meta, weights."""
    allowed = tuple(policies)
    if checkpoint is None:
        raise ValueError(f"the {'/'.join(allowed)} policy needs a trained checkpoint directory "
                         "(dpaftg train --config configs/policies/<method>.yaml ... --out DIR)")
    meta, tensors = read_checkpoint(checkpoint, None, device)
    if meta.get("policy") not in allowed:
        raise CheckpointError(f"{checkpoint}: a checkpoint of policy '{meta.get('policy')}', not {list(allowed)}")
    try:
        cfg = config_from_dict(meta["config"])
    except (ValidationError, ValueError, KeyError) as exc:
        msg = validation_message(exc) if isinstance(exc, ValidationError) else str(exc)
        raise CheckpointError(f"{checkpoint}: invalid policy config: {msg}") from None
    if cfg.policy != meta["policy"]:
        raise CheckpointError(f"{checkpoint}: header names '{meta['policy']}', its config '{cfg.policy}'")
    try:
        spec = DatasetSpec.from_dict(meta["dataset"])
        norms = NormalizerSet.from_dict(meta["normalizers"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{checkpoint}: invalid dataset or normalisers entry: {exc}") from None
    return cfg, spec, norms, meta, tensors


def load_model(checkpoint: str | Path, policies: Iterable[str], config_cls: type, build: Callable[..., Any],
               *, device: str | torch.device, what: str) -> tuple[Any, NormalizerSet, dict[str, Any]]:
    """A baseline checkpoint's network (eval mode, strict key/shape check), normalisers and metadata."""
    cfg, spec, norms, meta, tensors = load_header(checkpoint, policies, device)
    if not isinstance(cfg, config_cls):
        raise CheckpointError(f"{checkpoint}: not {what} config")
    model = build(cfg, spec).to(device)
    check_state(model, tensors, str(checkpoint))
    return model.eval(), norms, meta


def build_policy(cell: Any, checkpoint: str | Path | None, options: dict[str, Any], *, name: str,
                 config_file: str, load: Callable[..., tuple[Any, NormalizerSet, dict[str, Any]]],
                 policy_cls: type) -> Any:
    """The registered ``load_policy`` of a baseline: a trained checkpoint, checked against the cell."""
    if checkpoint is None:
        raise ValueError(f"the {name} policy needs a trained checkpoint directory "
                         f"(dpaftg train --config configs/policies/{config_file}.yaml --data DEMOS --out DIR)")
    device = options.pop("device", "cpu")
    model, norms, meta = load(checkpoint, device)
    if cell is not None:
        model.spec.check_cell(cell)
    return policy_cls(model, norms, meta, cell=cell, **options)


def require_stages(meta: Mapping[str, Any], needed: Iterable[str]) -> None:
    done = set(meta.get("stages_done", []))
    if not set(needed) <= done:
        raise CheckpointError(f"checkpoint is not fully trained: stages done {sorted(done)}, needed {sorted(needed)}")


def chunk_index(plan_stamp: float, now: float, control_hz: float) -> int:
    """Row of a chunk (which starts at its observation time) that belongs to control time ``now``."""
    return max(0, round((now - plan_stamp) * control_hz))


class IoAdapter:
    """Observations -> normalised arrays, normalised outputs -> ``Action``, for one dataset spec."""

    def __init__(self, spec: DatasetSpec, norms: NormalizerSet, *, history_steps: int,
                 image_size: tuple[int, int], cell: Any = None, who: str = "policy") -> None:
        self.spec, self.who = spec, who
        self.history_steps, self.image_size = history_steps, tuple(image_size)
        self.norm = {k: norms.require(k, d) for k, d in
                     (("action", spec.action_dim), ("gripper", spec.gripper_dim), ("wrench", spec.wrench_dim),
                      ("q", spec.action_dim), ("qd", spec.action_dim))}
        self.out_mean = np.concatenate([self.norm["action"].mean, self.norm["gripper"].mean])
        self.out_std = np.concatenate([self.norm["action"].std, self.norm["gripper"].std])
        widths = {g.name: g.max_width for g in getattr(cell, "grippers", ())} if cell is not None else {}
        self.max_width = np.array([widths.get(g, np.inf) for g in spec.gripper_order])

    @property
    def out_dim(self) -> int:
        return self.spec.action_dim + self.spec.gripper_dim

    # -- slow observation ---------------------------------------------------------------------------
    def _stack(self, table: Mapping[str, Any], names: tuple[str, ...], widths: list[int], what: str) -> np.ndarray:
        try:
            parts = [np.asarray(table[n], dtype=np.float64).reshape(-1, w) for n, w in zip(names, widths, strict=True)]
        except KeyError as exc:
            raise ValueError(f"{self.who}.plan: slow observation has no {what} {exc}") from None
        if not parts:
            return np.zeros((self.history_steps, 0))
        rows = min(p.shape[0] for p in parts)
        if rows == 0:
            raise ValueError(f"{self.who}.plan: empty {what} history")
        arr = np.concatenate([p[-rows:] for p in parts], axis=1)
        t_h = self.history_steps
        return arr[history_rows(arr.shape[0] - 1, t_h)] if arr.shape[0] < t_h else arr[-t_h:]

    def slow_arrays(self, slow: SlowObservation) -> tuple[np.ndarray, np.ndarray]:
        """Normalised (T_h, 6 S) wrench and (T_h, A) joint histories, oldest first; refuses NaN/inf."""
        spec = self.spec
        q = self._stack(slow.joint_history, spec.robot_order, list(spec.dofs), "joint history of")
        f = self._stack(slow.wrench_history, spec.force_sensor_order, [6] * len(spec.force_sensor_order),
                        "wrench history of")
        f = f[-q.shape[0]:] if f.shape[1] else np.zeros((q.shape[0], 0))
        qn, fn = self.norm["q"].normalize(q), self.norm["wrench"].normalize(f)
        if not (np.all(np.isfinite(qn)) and np.all(np.isfinite(fn))):
            raise ValueError(f"{self.who}.plan: joint or wrench history contains NaN or inf")
        return fn, qn

    def images(self, slow: SlowObservation) -> np.ndarray | None:
        """(C, 3, h, w) uint8: the newest frame of each camera of the spec, resized as in training."""
        if not self.spec.camera_order:
            return None
        frames = []
        for cam in self.spec.camera_order:
            seq = slow.images.get(cam)
            if not seq:
                raise ValueError(f"{self.who}.plan: no frame from camera '{cam}'")
            frames.append(resize_images(seq[-1].color[None], self.image_size)[0])
        return np.stack(frames).transpose(0, 3, 1, 2)

    # -- fast observation ---------------------------------------------------------------------------
    def wrench_now(self, obs: FastObservation) -> np.ndarray:
        try:
            parts = [obs.wrenches[s].as_vector() for s in self.spec.force_sensor_order]
        except KeyError as exc:
            raise ValueError(f"{self.who}.act: fast observation has no force sensor {exc}") from None
        fn = self.norm["wrench"].normalize(np.concatenate(parts) if parts else np.zeros(0))
        if not np.all(np.isfinite(fn)):
            raise ValueError(f"{self.who}.act: non-finite wrench")
        return fn

    def fast_vector(self, obs: FastObservation) -> np.ndarray:
        """Normalised [F_t, q_t, qdot_t] (robots and sensors in the spec's order)."""
        try:
            joints = [obs.joints[r] for r in self.spec.robot_order]
        except KeyError as exc:
            raise ValueError(f"{self.who}.act: fast observation has no robot {exc}") from None
        q = self.norm["q"].normalize(np.concatenate([j.q for j in joints]))
        qd = self.norm["qd"].normalize(np.concatenate([j.qd for j in joints]))
        out = np.concatenate([self.wrench_now(obs), q, qd])
        if not np.all(np.isfinite(out)):
            raise ValueError(f"{self.who}.act: non-finite fast observation (q, qdot or wrench)")
        return out

    # -- output -------------------------------------------------------------------------------------
    def hold(self, obs: FastObservation) -> Action:
        """Zero joint velocities, each gripper holding its measured width (before the first plan)."""
        spec = self.spec
        grip = {g: spec.gripper_command(g, min(max(obs.grippers[g].width, 0.0), float(w)))
                for g, w in zip(spec.gripper_order, self.max_width, strict=True) if g in obs.grippers}
        return Action({r: np.zeros(d) for r, d in zip(spec.robot_order, spec.dofs, strict=True)}, grip)

    def action(self, out: np.ndarray, *, normalised: bool = True) -> Action:
        """[joint velocities (A), gripper widths (G)] (normalised by default) -> Action; refuses NaN/inf."""
        out = np.asarray(out, dtype=np.float64).reshape(-1)
        if out.shape != (self.out_dim,):
            raise ValueError(f"{self.who}: output of {out.shape[0]} values, expected {self.out_dim}")
        if normalised:
            out = out * self.out_std + self.out_mean
        if not np.all(np.isfinite(out)):
            raise ValueError(f"{self.who}: the network produced a non-finite action")
        spec = self.spec
        vel, i = {}, 0
        for r, d in zip(spec.robot_order, spec.dofs, strict=True):
            vel[r] = out[i:i + d]
            i += d
        widths = np.clip(out[spec.action_dim:], 0.0, self.max_width)
        return Action(vel, {g: spec.gripper_command(g, float(w))
                            for g, w in zip(spec.gripper_order, widths, strict=True)})
