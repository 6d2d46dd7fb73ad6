"""Safety shield and safety monitor settings. Gains are rates (1/s), never per-step fractions."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from dpaftg_ctrl.config.base import PositiveFloat, StrictModel, Vec3

__all__ = ["SafetyConfig", "WorkspaceBox"]


class WorkspaceBox(StrictModel):
    """Axis-aligned box (world frame, m) that a robot's tool point must stay in."""

    min: Vec3
    max: Vec3

    @model_validator(mode="after")
    def _ordered(self) -> WorkspaceBox:
        if any(lo >= hi for lo, hi in zip(self.min, self.max, strict=True)):
            raise ValueError(f"workspace box min {self.min} must be below max {self.max} on every axis")
        return self


class SafetyConfig(StrictModel):
    backend: Literal["osqp", "daqp", "quadprog", "proxqp", "clarabel", "piqp"] = "osqp"
    velocity_fraction: float = Field(0.8, gt=0, le=1, description="share of the robot's velocity limits")
    acceleration_limit: PositiveFloat | tuple[PositiveFloat, ...] = Field(
        10.0, description="joint acceleration limit (rad/s^2), one value or one per joint")
    position_margin: float = Field(0.05, ge=0, description="kept from each joint position limit (rad)")
    command_weights: tuple[PositiveFloat, ...] | None = Field(None, description="QP weights per joint")
    force_limit: PositiveFloat = Field(35.0, description="F_max of the force barrier (N)")
    force_barrier_gain: PositiveFloat = Field(
        0.004, description="k of n.J qdot <= k (F_max - |F|), (m/s)/N")
    force_activation: float = Field(5.0, ge=0, description="|F| (N) below which the force row is inactive")
    force_filter_hz: PositiveFloat = Field(30.0, description="low-pass cut-off of the measured force")
    force_abort: PositiveFloat = Field(60.0, description="safety monitor: abort above this |F| (N)")
    workspace: dict[str, WorkspaceBox] = Field(default_factory=dict, description="per robot name")
    workspace_rate: PositiveFloat = Field(10.0, description="barrier rate of the workspace rows (1/s)")
    min_arm_distance: float = Field(0.10, ge=0, description="between the two arms' capsules (m)")
    distance_rate: PositiveFloat = Field(10.0, description="barrier rate of the distance rows (1/s)")
    slack_penalty: PositiveFloat = Field(1.0e4, description="weight of the soft rows' slack")
    tracking_error_limit: PositiveFloat = Field(0.15, description="|q_cmd - q| that stops the cell (rad)")
    stale_joint_s: PositiveFloat = Field(0.05, description="joint states older than this stop the cell")
    stale_force_s: PositiveFloat = Field(0.05, description="wrenches older than this stop the cell")
    stale_camera_s: PositiveFloat = Field(0.5, description="camera frames older than this stop the cell")
    stale_gripper_s: PositiveFloat = Field(0.5)
    limit_tolerance: float = Field(
        0.01, ge=0, description="q beyond a margin-shrunk joint limit by more than this (rad): filter brakes")
    acceleration_relax: float = Field(
        0.5, ge=0, description="share of accel*dt by which an acceleration row may yield to a position row")
    solver_time_limit_s: float = Field(
        0.0, ge=0, description="OSQP solves running longer fail (and brake); 0: no limit (deterministic)")
    distance_activation: float = Field(
        0.3, gt=0, description="capsule pairs further than min_arm_distance + this (m) get no distance row")
    distance_rows: int = Field(2, ge=1, description="closest capsule pairs that get a distance row")
    monitor_joint_margin: float = Field(
        0.01, ge=0, description="safety monitor: q this close to the model's joint limit (rad) stops the cell")
    monitor_workspace_margin: float = Field(
        0.03, ge=0, description="safety monitor: tool point this far outside its workspace box (m) stops")

    @model_validator(mode="after")
    def _barrier_below_abort(self) -> SafetyConfig:
        if self.force_limit >= self.force_abort:
            raise ValueError(f"force_limit ({self.force_limit} N) must be below force_abort "
                             f"({self.force_abort} N)")
        return self
