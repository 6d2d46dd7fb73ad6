"""The MoCap calibration file: MoCap-to-world, rigid-body-to-tool per arm, clock alignment and import bounds.

Validated like the cell files (pydantic over the line-keeping YAML loader): every fault names the file, the
line and the key. Example (docs/mocap.md)::

    mocap_to_world: {xyz: [0.5, 0.0, 0.0], rpy: [1.5708, 0.0, 0.0]}   # world <- MoCap frame (Motive is y-up)
    arms:
      chisel_arm: {rigid_body: chisel, body_to_tool: {xyz: [0.0, 0.0, 0.152], rpy: [0.0, 0.0, 0.0]}}
      gripper_arm: {rigid_body: gripper, body_to_tool: {xyz: [0.0, 0.0, 0.11]}}
    clock: {method: offset, offset_s: 0.0}
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from dpaftg_ctrl.config.base import Pose, PositiveFloat, StrictModel, validate_source
from dpaftg_ctrl.config.errors import ConfigError
from dpaftg_ctrl.config.yaml_source import YamlSource, load_yaml, parse_yaml

__all__ = ["ArmTrack", "ClockAlignment", "IKSettings", "MocapCalibration", "TrackChecks", "load_calibration",
           "parse_calibration"]


class ArmTrack(StrictModel):
    rigid_body: str = Field(description="Motive rigid body that the demonstrator's tool carries")
    body_to_tool: Pose = Field(default_factory=Pose,
                               description="rigid-body frame <- the robot's tool frame (pivot calibration)")
    markers: dict[str, tuple[float, float, float]] | None = Field(
        None, description="the rigid body's markers in its own frame (m), by label: needed to read C3D files, "
                          "which hold markers only (Motive's rigid body definition)")


class ClockAlignment(StrictModel):
    """How MoCap time maps onto the host clock of the F/T, gripper and camera logs: t_host = t_mocap + offset.

    ``offset``: the offset is given (``offset_s``), e.g. from a hardware sync or an earlier tap calibration.
    ``taps``: ``offset_s`` is only the first guess; the importer finds the offset that best matches the
    tool-tip impacts seen by the F/T sensor (force rising above ``tap_force_n``) with the chisel tip's
    deceleration peaks in the MoCap track, and states the residual of that match.
    """

    method: Literal["offset", "taps"] = "offset"
    offset_s: float = 0.0
    tap_force_n: PositiveFloat = 15.0
    search_s: PositiveFloat = Field(0.5, description="taps: offsets searched around offset_s (s)")


class TrackChecks(StrictModel):
    max_gap_s: PositiveFloat = Field(0.1, description="longer losses of a rigid body refuse the episode")
    outlier_position_m: PositiveFloat = Field(0.01, description="jump from the local median that is an outlier")
    outlier_rotation_rad: PositiveFloat = Field(0.1)
    marker_tolerance_m: PositiveFloat = Field(0.004, description="labelled marker off its body layout")
    smoothing_hz: PositiveFloat | None = Field(
        6.0, description="zero-phase low-pass of the cleaned poses (-3 dB, Hz); null: none. MoCap noise at "
                         "120 Hz would otherwise ask the IK for accelerations far above the shield's")


class IKSettings(StrictModel):
    position_tolerance_m: PositiveFloat = Field(0.003, description="tool-tip tracking residual that refuses")
    rotation_tolerance_rad: PositiveFloat = Field(0.03)
    posture_weight: PositiveFloat = Field(1.0e-3, description="pull toward the stated posture (redundancy)")
    posture_gain: PositiveFloat = Field(1.0, description="rate (1/s) of the posture pull")
    iterations: int = Field(3, ge=1, le=20, description="Gauss-Newton passes per control step")
    rotation_weight_m: PositiveFloat = Field(0.1, description="m per rad: weight of orientation vs position")


class MocapCalibration(StrictModel):
    mocap_to_world: Pose = Field(default_factory=Pose, description="world <- MoCap frame")
    arms: dict[str, ArmTrack]
    posture: dict[str, tuple[float, ...]] = Field(
        default_factory=dict, description="per arm: the posture that resolves redundancy (default initial_q)")
    clock: ClockAlignment = Field(default_factory=ClockAlignment)
    track: TrackChecks = Field(default_factory=TrackChecks)
    ik: IKSettings = Field(default_factory=IKSettings)
    gripper_width: dict[str, float] = Field(
        default_factory=dict, description="per gripper: a constant width (m) when there is no gripper log")


def _checked(src: YamlSource) -> tuple[MocapCalibration, YamlSource]:
    return validate_source(MocapCalibration, src), src


def load_calibration(path: str | Path) -> tuple[MocapCalibration, YamlSource]:
    """Load a calibration file; raises :class:`ConfigError` (file:line: key: reason)."""
    return _checked(load_yaml(path))


def parse_calibration(text: str, file: str = "<string>") -> tuple[MocapCalibration, YamlSource]:
    return _checked(parse_yaml(text, file))


def check_against_cell(cal: MocapCalibration, src: YamlSource, cell: object) -> None:
    """Refuse arms and postures that do not fit the cell (names, joint counts, joint limits)."""

    faults = []
    robots = {r.name: r for r in cell.robots}  # type: ignore[attr-defined]
    for name in cal.arms:
        if name not in robots:
            faults.append(src.fault(("arms", name), f"no robot named '{name}' in cell (robots: {sorted(robots)})"))
    for name, q in cal.posture.items():
        if name not in robots:
            faults.append(src.fault(("posture", name), f"no robot named '{name}' in cell"))
            continue
        model = robots[name].robot_model(placed=False)
        if len(q) != model.dof:
            faults.append(src.fault(("posture", name), f"expected {model.dof} joint values, got {len(q)}"))
            continue
        for j, (v, lo, hi) in enumerate(zip(q, model.limits.q_min, model.limits.q_max, strict=True)):
            if not lo <= v <= hi:
                faults.append(src.fault(("posture", name, j), f"{v} is outside the joint limits [{lo:.3f}, "
                                                              f"{hi:.3f}]"))
    grippers = {g.name for g in cell.grippers}  # type: ignore[attr-defined]
    for name in cal.gripper_width:
        if name not in grippers:
            faults.append(src.fault(("gripper_width", name), f"no gripper named '{name}' in cell"))
    if faults:
        raise ConfigError(faults)
