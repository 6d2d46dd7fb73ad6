"""DPA-FTG under the two-rate protocol (docs/architecture.md): ``plan`` = pi_task's snapped latent,
``act`` = pi_motion.

``load_policy(cell, checkpoint, **options)`` is the loader of the ``dpaftg`` row of
``dpaftg_ctrl.policy_registry``.
Options: ``sampler`` ("ddim" | "ddpm"), ``ddim_steps``, ``seed``, ``device`` (planner), ``planner_threads``,
``plan_samples`` (latents drawn per plan, one batch; the code most of them snap to is published),
``fast_planner`` (default true: a one-latent plan denoises with ``SingleLatentUnet``, the U-Net as numpy
products, ~10x cheaper than torch's dispatch here and equal to it; false runs the torch reference),
``keep_votes`` (see ``_vote``), ``grip_min_ticks`` (default: the config's ``motion.grip_min_ticks``; see
``_grip_widths``).
pi_motion always runs on the CPU in numpy (``MotionStepper``), one tick per ``act`` call.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import ValidationError

from dpaftg_ctrl.policies.checkpoint import CheckpointError, check_state, read_checkpoint, validation_message
from dpaftg_ctrl.policies.config import DpaftgConfig
from dpaftg_ctrl.policies.data.episodes import DatasetSpec, resize_images
from dpaftg_ctrl.policies.data.normalizer import NormalizerSet
from dpaftg_ctrl.policies.data.windows import history_rows
from dpaftg_ctrl.policies.model import DpaftgModel
from dpaftg_ctrl.policies.motion import MotionStepper
from dpaftg_ctrl.policies.nets.unet1d_fast import SingleLatentUnet
from dpaftg_ctrl.policy import Plan, Policy, PolicyRequirements
from dpaftg_ctrl.types import Action, FastObservation, SlowObservation

__all__ = ["DpaftgPolicy", "load_policy", "load_trained"]


def load_trained(checkpoint: str | Path, device: str | torch.device = "cpu"
                 ) -> tuple[DpaftgModel, NormalizerSet, dict[str, Any]]:
    """Rebuild the networks from a checkpoint's config and dataset spec; strict key and shape checks."""
    meta, tensors = read_checkpoint(checkpoint, "dpaftg", device)
    try:
        cfg = DpaftgConfig.model_validate(meta["config"])
    except ValidationError as exc:
        raise CheckpointError(f"{checkpoint}: invalid policy config: {validation_message(exc)}") from None
    try:
        spec = DatasetSpec.from_dict(meta["dataset"])
        norms = NormalizerSet.from_dict(meta["normalizers"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{checkpoint}: invalid dataset or normalisers entry: {exc}") from None
    model = DpaftgModel(cfg, spec, load_image_weights=False).to(device)
    check_state(model, tensors, str(checkpoint))
    model.eval()
    return model, norms, meta


class DpaftgPolicy(Policy):
    name = "dpaftg"

    def __init__(self, model: DpaftgModel, norms: NormalizerSet, meta: dict[str, Any], *, cell: Any = None,
                 sampler: str | None = None, ddim_steps: int | None = None, seed: int = 0,
                 planner_threads: int | None = None, plan_samples: int | None = None,
                 fast_planner: bool = True, keep_votes: int = 0, grip_min_ticks: int | None = None) -> None:
        self.model, self.cfg, self.spec = model.eval(), model.cfg, model.spec
        if plan_samples is None:
            plan_samples = self.cfg.planner.plan_samples
        if int(plan_samples) < 1:
            raise ValueError(f"plan_samples must be at least 1, got {plan_samples}")
        self.plan_samples = int(plan_samples)
        if not 0 <= int(keep_votes) <= self.plan_samples:
            raise ValueError(f"keep_votes must be between 0 and plan_samples ({self.plan_samples}), got {keep_votes}")
        self.keep_votes = int(keep_votes)
        if grip_min_ticks is None:
            grip_min_ticks = self.cfg.motion.grip_min_ticks
        if int(grip_min_ticks) < 1:
            raise ValueError(f"grip_min_ticks must be at least 1, got {grip_min_ticks}")
        self.grip_min_ticks = int(grip_min_ticks)
        self.meta = meta
        stages = set(meta.get("stages_done", []))
        needed = {"vqvae", "motion"} | ({"planner"} if model.planner is not None else set())
        if not needed <= stages:
            raise CheckpointError(f"checkpoint is not fully trained: stages done {sorted(stages)}, "
                                  f"needed {sorted(needed)}")
        self.sampler = sampler or self.cfg.planner.sampler
        self.ddim_steps = ddim_steps or self.cfg.planner.ddim_steps
        if self.sampler not in ("ddim", "ddpm"):
            raise ValueError(f"sampler must be 'ddim' or 'ddpm', got '{self.sampler}'")
        self.planner_threads = planner_threads
        self.seed = seed
        self.device = next(model.parameters()).device
        dims, spec = model.dims, self.spec
        self._norm = {k: (norms.require(k, d).mean, norms.require(k, d).std) for k, d in
                      (("action", spec.action_dim), ("gripper", spec.gripper_dim), ("wrench", dims.force_dim),
                       ("q", spec.action_dim), ("qd", spec.action_dim))}
        self._latent_norm = norms.get("latent")
        if model.planner is not None and self._latent_norm is None:
            raise CheckpointError("checkpoint has a planner but no latent normaliser")
        fast_keys = (["wrench"] if dims.use_force_fast else []) + ["q", "qd"]
        self._fast_mean = np.concatenate([self._norm[k][0] for k in fast_keys])
        self._fast_std = np.concatenate([self._norm[k][1] for k in fast_keys])
        self._out_mean = np.concatenate([self._norm["action"][0], self._norm["gripper"][0]])
        self._out_std = np.concatenate([self._norm["action"][1], self._norm["gripper"][1]])
        widths = {g.name: g.max_width for g in getattr(cell, "grippers", ())} if cell is not None else {}
        self._max_width = np.array([widths.get(g, np.inf) for g in spec.gripper_order])
        codebook = model.vqvae.codebook.embed.detach().cpu().double().numpy()
        self._codebook = codebook
        fixed = self.cfg.ablation.fixed_skill
        self._fixed = meta.get("fixed_skill") if fixed == "most_used" else fixed
        self.stepper = MotionStepper(model.motion)
        self._fast_unet: SingleLatentUnet | None = None
        planner = model.planner
        if not isinstance(fast_planner, bool):
            raise ValueError(f"fast_planner must be true or false, got {fast_planner!r}")
        if (fast_planner and planner is not None and planner.cfg.latent_horizon == 1
                and self.device.type == "cpu"):
            self._fast_unet = SingleLatentUnet(planner.unet, planner.cfg.train_steps)
        self.reset(seed)

    @property
    def requirements(self) -> PolicyRequirements:
        cams = self.spec.camera_order if self.model.planner is not None else ()
        return PolicyRequirements(cameras=tuple(cams), image_size=tuple(self.cfg.data.image_size) if cams else None,
                                  image_history=1, history_steps=self.cfg.data.history_steps,
                                  history_stride=self.cfg.data.history_stride)

    def reset(self, seed: int | None = None) -> None:
        self._gen = torch.Generator(device=self.device).manual_seed(self.seed if seed is None else seed)
        self.stepper.h = np.zeros(self.stepper.hidden)
        self._active_plan: Plan | None = None
        self._started = False
        self._last_code: int | None = None
        self._grip_recent: deque[np.ndarray] = deque(maxlen=self.grip_min_ticks)  # see _grip_widths

    # -- slow loop ----------------------------------------------------------------------------------
    def _stack(self, table: Any, names: tuple[str, ...], what: str, width: int) -> np.ndarray:
        try:
            parts = [np.asarray(table[n], dtype=np.float64).reshape(-1, width) for n in names]
        except KeyError as exc:
            raise ValueError(f"dpaftg.plan: slow observation has no {what} {exc}") from None
        if not parts:
            return np.zeros((1, 0))
        rows = min(p.shape[0] for p in parts)
        return np.concatenate([p[-rows:] for p in parts], axis=1)

    def _history(self, arr: np.ndarray, what: str) -> np.ndarray:
        if arr.shape[0] == 0:
            raise ValueError(f"dpaftg.plan: empty {what} history")
        t_h = self.cfg.data.history_steps
        return arr[history_rows(arr.shape[0] - 1, t_h)] if arr.shape[0] < t_h else arr[-t_h:]

    def snap(self, latent: np.ndarray) -> tuple[np.ndarray, int]:
        if self.cfg.ablation.no_vq:
            return latent, -1
        k = int(np.argmin(((self._codebook - latent[None, :]) ** 2).sum(1)))
        return self._codebook[k].copy(), k

    def _vote(self, latents: np.ndarray) -> np.ndarray:
        """Of several sampled latents (S, D_z), one that snaps to the code most of them snap to.

        With one sample this is that sample. A single draw from p(z | o) lands in a rare mode now and then
        (e.g. the gripper's descent code during chiseling), and the motion policy then executes it for a whole
        planner period; the majority of a few draws is the distribution's most probable skill.

        With ``keep_votes`` k > 0 the previous plan's code is kept while at least k draws still snap to it
        (hysteresis): where two skills are about equally likely, as at the sheet's edge before the chisel
        enters, the plain majority flips between them from plan to plan and the motion policy restarts a
        different skill every 0.2 s.
        """
        if len(latents) == 1 or self.cfg.ablation.no_vq:
            return latents[0]
        codes = ((latents[:, None, :] - self._codebook[None]) ** 2).sum(-1).argmin(1)
        counts = np.bincount(codes, minlength=len(self._codebook))
        chosen = int(counts.argmax())
        if self.keep_votes and self._last_code is not None and counts[self._last_code] >= self.keep_votes:
            chosen = self._last_code
        return latents[int(np.flatnonzero(codes == chosen)[0])]

    def plan(self, slow_obs: SlowObservation) -> Plan:
        if self._fixed is not None:
            return Plan(slow_obs.stamp, self._codebook[int(self._fixed)].copy(), {"skill": int(self._fixed)})
        planner = self.model.planner
        assert planner is not None
        spec = self.spec
        dofs = dict(zip(spec.robot_order, spec.dofs, strict=True))
        q = np.concatenate([self._stack(slow_obs.joint_history, (r,), "joint history of", dofs[r])
                            for r in spec.robot_order], axis=1)
        q = self._history(q, "joint")
        f = (self._history(self._stack(slow_obs.wrench_history, spec.force_sensor_order, "wrench history of", 6),
                           "wrench") if spec.force_sensor_order else np.zeros((q.shape[0], 0)))
        qn = (q - self._norm["q"][0]) / self._norm["q"][1]
        fn = (f - self._norm["wrench"][0]) / self._norm["wrench"][1]
        if not (np.all(np.isfinite(qn)) and np.all(np.isfinite(fn))):
            raise ValueError("dpaftg.plan: joint or wrench history contains NaN or inf")
        images = None
        if spec.camera_order:
            frames = []
            for cam in spec.camera_order:
                seq = slow_obs.images.get(cam)
                if not seq:
                    raise ValueError(f"dpaftg.plan: no frame from camera '{cam}'")
                frames.append(resize_images(seq[-1].color[None], tuple(self.cfg.data.image_size))[0])
            images = torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2)[None].to(self.device)
        threads = torch.get_num_threads()
        if self.planner_threads:
            torch.set_num_threads(self.planner_threads)
        try:
            with torch.inference_mode():
                cond = planner.condition(images, torch.from_numpy(fn).float()[None].to(self.device),
                                         torch.from_numpy(qn).float()[None].to(self.device))
                cond = cond.expand(self.plan_samples, -1)
                eps_fn = None
                if self._fast_unet is not None:
                    self._fast_unet.prepare(cond.double().numpy())
                    eps_fn = self._fast_unet.eps_fn()
                z = planner.sample(cond, sampler=self.sampler, steps=self.ddim_steps, generator=self._gen,
                                   eps_fn=eps_fn)
        finally:
            torch.set_num_threads(threads)
        assert self._latent_norm is not None
        latents = self._latent_norm.denormalize(z[:, 0].double().cpu().numpy())
        if not np.all(np.isfinite(latents)):
            raise ValueError("dpaftg.plan: the planner produced a non-finite latent")
        snapped, k = self.snap(self._vote(latents))
        self._last_code = k
        steps = self.cfg.planner.train_steps if self.sampler == "ddpm" else self.ddim_steps
        return Plan(slow_obs.stamp, snapped, {"skill": k, "sampler": self.sampler, "steps": steps})

    # -- fast loop ----------------------------------------------------------------------------------
    def _fast_vector(self, obs: FastObservation) -> np.ndarray:
        spec = self.spec
        parts: list[np.ndarray] = []
        try:
            if self.model.dims.use_force_fast:
                for s in spec.force_sensor_order:
                    w = obs.wrenches[s]
                    parts += [w.force, w.torque]
            joints = [obs.joints[r] for r in spec.robot_order]
        except KeyError as exc:
            raise ValueError(f"dpaftg.act: fast observation has no device {exc}") from None
        parts += [j.q for j in joints] + [j.qd for j in joints]
        return (np.concatenate(parts) - self._fast_mean) / self._fast_std

    def act(self, plan: Plan | None, fast_obs: FastObservation) -> Action:
        spec = self.spec
        if plan is None or plan.payload is None:
            grip = {g: spec.gripper_command(g, fast_obs.grippers[g].width) for g in spec.gripper_order
                    if g in fast_obs.grippers}
            return Action({r: np.zeros(d) for r, d in zip(spec.robot_order, spec.dofs, strict=True)}, grip)
        if plan is not self._active_plan:
            z = np.asarray(plan.payload, dtype=np.float64)
            if z.shape != (self.model.vqvae.latent_dim,) or not np.all(np.isfinite(z)):
                raise ValueError(f"dpaftg.act: plan payload must be a finite ({self.model.vqvae.latent_dim},) latent")
            reset = self.cfg.motion.hidden_reset == "plan" or not self._started
            self.stepper.start_plan(z, reset_hidden=reset)
            self._active_plan, self._started = plan, True
        fast = self._fast_vector(fast_obs)
        if not np.all(np.isfinite(fast)):  # refused before it can poison the hidden state
            raise ValueError("dpaftg.act: non-finite fast observation (q, qdot or wrench)")
        h_before = self.stepper.h
        out = self.stepper.step(fast) * self._out_std + self._out_mean
        if not np.all(np.isfinite(out)):
            self.stepper.h = h_before
            raise ValueError("dpaftg.act: pi_motion produced a non-finite action")
        a = spec.action_dim
        vel, i = {}, 0
        for r, d in zip(spec.robot_order, spec.dofs, strict=True):
            vel[r] = out[i:i + d]
            i += d
        widths = self._grip_widths(out[a:])
        return Action(vel, {g: spec.gripper_command(g, float(w))
                            for g, w in zip(spec.gripper_order, widths, strict=True)})

    def _grip_widths(self, raw: np.ndarray) -> np.ndarray:
        """pi_motion's gripper outputs as width commands: clipped to [0, max width], and with ``grip_min_ticks``
        N > 1 the narrowest width predicted over the newest N ticks.

        A closing passes at once; an opening is commanded once it has been predicted N ticks in a row, and an
        excursion shorter than that not at all. The demonstrations' gripper command has two levels (0, closed;
        40 mm or more, open); its regression answers a jolt (the gripper arm springing up as the last bonds let
        go) with 10-25 mm for a tick or three, and any command wider than the grasp opens it: the sheet dropped
        the instant it came free (docs/learning.md, twelfth round).
        """
        widths = np.clip(raw, 0.0, self._max_width)
        if self.grip_min_ticks == 1:
            return widths
        self._grip_recent.append(widths)
        return np.min(self._grip_recent, axis=0)


def load_policy(cell: Any, checkpoint: str | Path | None, **options: Any) -> DpaftgPolicy:
    """``checkpoint`` None: the checkpoint shipped with the package (``policies/shipped/dpaftg``)."""
    if checkpoint is None:
        from dpaftg_ctrl.policies.shipped import shipped_checkpoint

        try:
            checkpoint = shipped_checkpoint("dpaftg")
        except FileNotFoundError as exc:
            raise ValueError(str(exc)) from None
    device = options.pop("device", "cpu")
    model, norms, meta = load_trained(checkpoint, device)
    if cell is not None:
        model.spec.check_cell(cell)
    return DpaftgPolicy(model, norms, meta, cell=cell, **options)
