"""Episodes read from an EpisodeStore into arrays, and the dataset's dimensions (its DatasetSpec).

The policy's dimensions (robots, dofs, force sensors, grippers, cameras) come from the episodes' attrs, so
one code path serves any cell; ``DatasetSpec.check_cell`` refuses a cell that does not match a checkpoint.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dpaftg_ctrl.types import GripperCommand

__all__ = ["DatasetSpec", "EpisodeArrays", "load_episodes", "resize_images", "split_episodes"]


@dataclass(frozen=True)
class DatasetSpec:
    robot_order: tuple[str, ...]
    dofs: tuple[int, ...]
    force_sensor_order: tuple[str, ...]
    gripper_order: tuple[str, ...]
    camera_order: tuple[str, ...]
    control_hz: float
    planner_hz: float
    # the grip force (N) each gripper was commanded while closing in the demonstrations (the largest of any
    # episode; episode attr ``gripper_force``), which the policy commands with its learned widths; None: not
    # recorded (the GripperCommand default). Not a dimension: episodes may differ in it.
    gripper_force: tuple[float, ...] | None = field(default=None, compare=False)

    @property
    def action_dim(self) -> int:
        return int(sum(self.dofs))

    @property
    def gripper_dim(self) -> int:
        return len(self.gripper_order)

    @property
    def wrench_dim(self) -> int:
        return 6 * len(self.force_sensor_order)

    def to_dict(self) -> dict[str, Any]:
        return {"robot_order": list(self.robot_order), "dofs": list(self.dofs),
                "force_sensor_order": list(self.force_sensor_order), "gripper_order": list(self.gripper_order),
                "camera_order": list(self.camera_order), "control_hz": self.control_hz,
                "planner_hz": self.planner_hz,
                **({"gripper_force": list(self.gripper_force)} if self.gripper_force is not None else {})}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DatasetSpec:
        return cls(tuple(d["robot_order"]), tuple(int(x) for x in d["dofs"]), tuple(d["force_sensor_order"]),
                   tuple(d.get("gripper_order", ())), tuple(d.get("camera_order", ())), float(d["control_hz"]),
                   float(d["planner_hz"]),
                   tuple(float(f) for f in d["gripper_force"]) if d.get("gripper_force") is not None else None)

    def gripper_command(self, gripper: str, width: float) -> GripperCommand:
        """``width`` for ``gripper`` with the force its demonstrations closed with (GripperCommand's default
        when they recorded none). Widths are learned; the force is the demonstrator's, since a weaker grasp
        slips out during the peel."""
        if self.gripper_force is None or gripper not in self.gripper_order:
            return GripperCommand(width)
        return GripperCommand(width, self.gripper_force[self.gripper_order.index(gripper)])

    def check_cell(self, cell: Any) -> None:
        """Refuse a cell whose robots, dofs, force sensors, grippers or cameras differ from the data's."""
        from dpaftg_ctrl.robot_model import RobotModel

        faults: list[str] = []
        robots = tuple(r.name for r in cell.robots)
        if robots != self.robot_order:
            faults.append(f"robots {list(robots)} != trained {list(self.robot_order)}")
        else:
            dofs = tuple(RobotModel(name=r.model).dof for r in cell.robots)
            if dofs != self.dofs:
                faults.append(f"dofs {list(dofs)} != trained {list(self.dofs)}")
        sensors = tuple(s.name for s in cell.force_sensors)
        if sensors != self.force_sensor_order:
            faults.append(f"force sensors {list(sensors)} != trained {list(self.force_sensor_order)}")
        grippers = tuple(g.name for g in cell.grippers)
        if grippers != self.gripper_order:
            faults.append(f"grippers {list(grippers)} != trained {list(self.gripper_order)}")
        missing = sorted(set(self.camera_order) - {c.name for c in cell.cameras})
        if missing:
            faults.append(f"cameras {missing} of the policy are not in the cell")
        if abs(cell.rates.control_hz - self.control_hz) > 1e-9 or abs(cell.rates.planner_hz - self.planner_hz) > 1e-9:
            faults.append(f"rates {cell.rates.control_hz:g}/{cell.rates.planner_hz:g} Hz != trained "
                          f"{self.control_hz:g}/{self.planner_hz:g} Hz")
        if faults:
            raise ValueError(f"cell '{cell.name}' does not match the policy's data: " + "; ".join(faults))


@dataclass
class EpisodeArrays:
    """One episode's control-rate rows and its planner-rate camera frames (resized)."""

    name: str
    t: np.ndarray  # (N,)
    action: np.ndarray  # (N, A) nominal joint velocities
    gripper: np.ndarray  # (N, G) gripper width commands
    wrench: np.ndarray  # (N, 6 S)
    q: np.ndarray  # (N, A)
    qd: np.ndarray  # (N, A)
    frames_t: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> (M,)
    frames: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> (M, h, w, 3) uint8
    disturbed: bool = False  # recorded under a command disturbance (DART-style, `dpaftg collect --disturbance`)

    def __len__(self) -> int:
        return int(self.t.shape[0])


def resize_images(images: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(M, H, W, 3) uint8 -> (M, h, w, 3) uint8 by area interpolation (the planner does the same online)."""
    if images.shape[1:3] == tuple(size):
        return images
    x = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float()
    out = torch.nn.functional.interpolate(x, size=tuple(size), mode="area")
    return out.round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).numpy()


def _spec_of(attrs: Mapping[str, Any], streams: Sequence[str]) -> DatasetSpec:
    for key in ("robot_order", "dofs", "control_hz", "planner_hz"):
        if key not in attrs:
            raise ValueError(f"episode attrs lack '{key}'")
    grippers = attrs.get("gripper_order")
    if grippers is None:
        grippers = sorted(s.split("/", 1)[1] for s in streams if s.startswith("gripper/"))
    cameras = attrs.get("camera_order")
    if cameras is None:
        cameras = sorted(s.split("/", 1)[1] for s in streams if s.startswith("camera/"))
    return DatasetSpec(tuple(attrs["robot_order"]), tuple(int(d) for d in attrs["dofs"]),
                       tuple(attrs.get("force_sensor_order", ())), tuple(grippers), tuple(cameras),
                       float(attrs["control_hz"]), float(attrs["planner_hz"]))


def _field(ctrl: Mapping[str, np.ndarray], key: str, n: int, dim: int, name: str) -> np.ndarray:
    if key not in ctrl:
        if dim == 0:
            return np.zeros((n, 0))
        raise ValueError(f"episode {name}: control stream has no '{key}'")
    arr = np.asarray(ctrl[key], dtype=np.float64).reshape(n, -1)
    if arr.shape[1] != dim:
        raise ValueError(f"episode {name}: control/{key} has {arr.shape[1]} columns, expected {dim}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"episode {name}: control/{key} contains NaN or inf")
    return arr


def _succeeded(attrs: dict[str, Any]) -> bool:
    metrics = attrs.get("metrics")
    return not isinstance(metrics, dict) or "success" not in metrics or bool(metrics["success"])


def load_episodes(path: str | Path, *, cameras: Sequence[str] | None = None,
                  image_size: tuple[int, int] = (96, 96), with_images: bool = True,
                  successful_only: bool = False) -> tuple[DatasetSpec, list[EpisodeArrays]]:
    """Read every complete episode of the store at ``path``; all must share one DatasetSpec.

    ``successful_only`` keeps the episodes whose recorded metrics say ``success`` (an episode without metrics,
    such as an imported human demonstration, counts as successful)."""
    from dpaftg_ctrl.recording import EpisodeStore

    store = EpisodeStore(path, mode="r")
    names = store.episodes()
    if not names:
        raise ValueError(f"no complete episodes in {path}")
    if successful_only:
        names = [n for n in names if _succeeded(store.read(n).attrs)]
        if not names:
            raise ValueError(f"no successful episodes in {path} (data.episodes: successful)")
    spec: DatasetSpec | None = None
    out: list[EpisodeArrays] = []
    forces: list[dict[str, float]] = []
    for name in names:
        ep = store.read(name)
        ep_spec = _spec_of(ep.attrs, ep.streams)
        recorded = ep.attrs.get("gripper_force")
        if isinstance(recorded, Mapping):
            forces.append({str(g): float(f) for g, f in recorded.items()})
        if cameras is not None:
            missing = sorted(set(cameras) - set(ep_spec.camera_order))
            if missing:
                raise ValueError(f"episode {name}: no camera {missing} (has {list(ep_spec.camera_order)})")
            ep_spec = DatasetSpec(**{**ep_spec.__dict__, "camera_order": tuple(cameras)})
        if not with_images:
            ep_spec = DatasetSpec(**{**ep_spec.__dict__, "camera_order": ()})
        if spec is None:
            spec = ep_spec
        elif ep_spec != spec:
            raise ValueError(f"episode {name}: dimensions {ep_spec} differ from the first episode's {spec}")
        ctrl = ep["control"]
        n = int(ctrl["t"].shape[0])
        arrays = EpisodeArrays(
            name=name, t=np.asarray(ctrl["t"], dtype=np.float64),
            action=_field(ctrl, "action", n, spec.action_dim, name),
            gripper=_field(ctrl, "gripper_cmd", n, spec.gripper_dim, name),
            wrench=_field(ctrl, "wrench", n, spec.wrench_dim, name),
            q=_field(ctrl, "q", n, spec.action_dim, name), qd=_field(ctrl, "qd", n, spec.action_dim, name),
            disturbed=any(float(ep.attrs.get(k, 0.0) or 0.0) > 0.0
                          for k in ("command_disturbance_std", "press_disturbance_std")))
        for cam in spec.camera_order:
            stream = ep[f"camera/{cam}"]
            arrays.frames_t[cam] = np.asarray(stream["t"], dtype=np.float64)
            arrays.frames[cam] = resize_images(np.asarray(stream["color"]), image_size)
        out.append(arrays)
    assert spec is not None
    if forces and spec.gripper_order:
        grip = [max((f[g] for f in forces if g in f), default=float("nan")) for g in spec.gripper_order]
        if all(np.isfinite(grip)):
            spec = replace(spec, gripper_force=tuple(grip))
    return spec, out


def split_episodes(episodes: Sequence[EpisodeArrays], val_fraction: float, seed: int
                   ) -> tuple[list[EpisodeArrays], list[EpisodeArrays]]:
    """Hold out whole episodes (never windows of a training episode) for validation."""
    n_val = round(len(episodes) * val_fraction)
    if val_fraction > 0 and len(episodes) > 1:
        n_val = max(1, n_val)
    n_val = min(n_val, len(episodes) - 1)
    order = np.random.default_rng(seed).permutation(len(episodes))
    val = {int(i) for i in order[:n_val]}
    return ([ep for i, ep in enumerate(episodes) if i not in val], [ep for i, ep in enumerate(episodes) if i in val])
