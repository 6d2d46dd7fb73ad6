"""Safety shield and safety monitor settings. Gains are rates (1/s), never per-step fractions."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from dpaftg_ctrl.config.base import StrictModel, Vec3
from dpaftg_ctrl.config.user_limits import LimitEntry

__all__ = ["MAX_FORCE_N", "SafetyConfig", "WorkspaceBox"]

MAX_FORCE_N = 200.0  # no force threshold above this: the task's forces are 0-60 N, the sensor's range 500 N
MAX_COORDINATE_M = 5.0  # a workspace box is in the cell, not kilometres away
Accel = Annotated[float, Field(gt=0, le=100.0)]  # rad/s^2; the robot kind's data sheet bound is checked too


class WorkspaceBox(StrictModel):
    """Axis-aligned box (world frame, m) that a robot's tool point must stay in."""

    min: Vec3
    max: Vec3

    @model_validator(mode="after")
    def _ordered(self) -> WorkspaceBox:
        if any(lo >= hi for lo, hi in zip(self.min, self.max, strict=True)):
            raise ValueError(f"workspace box min {self.min} must be below max {self.max} on every axis")
        if any(abs(v) > MAX_COORDINATE_M for v in (*self.min, *self.max)):
            raise ValueError(f"workspace box coordinates must be within +-{MAX_COORDINATE_M} m of the world origin")
        return self


class SafetyConfig(StrictModel):
    """Every number has a physical bound here; relations to the robots, rates and sensors are checked with the
    whole cell (``dpaftg_ctrl.config.cell``). The bounds are wide enough for any sane cell and narrow enough
    that no accepted value can make the shield's arithmetic meaningless (docs/safety.md, "The envelope")."""

    backend: Literal["osqp", "daqp", "quadprog", "proxqp", "clarabel", "piqp"] = "osqp"
    velocity_fraction: float = Field(0.8, gt=0, le=1, description="share of the robot's velocity limits")
    acceleration_limit: Accel | tuple[Accel, ...] = Field(
        10.0, description="joint acceleration limit (rad/s^2), one value or one per joint; at most the robot "
                          "kind's data sheet bound")
    position_margin: float = Field(0.05, ge=0, le=0.5, description="kept from each joint position limit (rad)")
    command_weights: tuple[Annotated[float, Field(ge=1e-3, le=1e3)], ...] | None = Field(
        None, description="QP weights per joint")
    force_limit: float = Field(35.0, gt=0, le=MAX_FORCE_N, description="F_max of the force barrier (N)")
    force_barrier_gain: float = Field(
        0.004, gt=0, le=0.05, description="k of n.J qdot <= k (F_max - |F|), (m/s)/N")
    force_activation: float = Field(5.0, ge=0, le=MAX_FORCE_N,
                                    description="|F| (N) below which the force row is inactive")
    force_filter_hz: float = Field(30.0, gt=0, le=1000, description="low-pass cut-off of the measured force")
    force_abort: float = Field(60.0, gt=0, le=MAX_FORCE_N, description="safety monitor: abort above this |F| (N)")
    workspace: dict[str, WorkspaceBox] = Field(default_factory=dict, description="per robot name")
    workspace_rate: float = Field(10.0, gt=0, le=100, description="barrier rate of the workspace rows (1/s)")
    min_arm_distance: float = Field(0.10, ge=0, le=0.5, description="between the two arms' capsules (m); > 0 "
                                                                   "for a pair")
    distance_rate: float = Field(10.0, gt=0, le=100, description="barrier rate of the distance rows (1/s)")
    distance_braking: float = Field(
        0.5, gt=0, le=1, description="share of the deceleration the acceleration limit gives a distance row that "
                                     "its braking bound counts on")
    slack_penalty: float = Field(1.0e4, ge=1.0, le=1.0e6, description="weight of the soft rows' slack (beyond "
                                                                       "1e6 the solver's tolerances break down)")
    tracking_error_limit: float = Field(0.15, gt=0, le=0.5, description="|q_cmd - q| that stops the cell (rad)")
    stale_joint_s: float = Field(0.05, gt=0, le=0.5, description="joint states older than this stop the cell")
    stale_force_s: float = Field(0.05, gt=0, le=0.5, description="wrenches older than this stop the cell")
    stale_camera_s: float = Field(0.5, gt=0, le=5.0, description="camera frames older than this stop the cell")
    stale_gripper_s: float = Field(0.5, gt=0, le=5.0)
    future_stamp_tolerance_s: float = Field(
        0.01, ge=0, le=0.1, description="a sample stamped further ahead of the tick than this is refused by the "
                                        "filter (its force barrier keeps the last good wrench) and stops the "
                                        "cell in the monitor (s)")
    limit_tolerance: float = Field(
        0.01, ge=0, le=0.05, description="q beyond a margin-shrunk joint limit by more than this (rad): filter "
                                         "brakes")
    acceleration_relax: float = Field(
        0.5, ge=0, le=1.0, description="share of accel*dt by which an acceleration row may yield to a position "
                                       "row")
    solver_time_limit_s: float = Field(
        0.0, ge=0, le=1.0, description="OSQP solves running longer fail (and brake); 0: no limit (deterministic); "
                                       "at most one control period")
    monitor_joint_margin: float = Field(
        0.01, ge=0, le=0.2, description="safety monitor: q this close to the model's joint limit (rad) stops the "
                                        "cell")
    monitor_workspace_margin: float = Field(
        0.03, ge=0, le=0.2, description="safety monitor: tool point this far outside its workspace box (m) stops")
    limits: tuple[LimitEntry, ...] = Field(
        (), max_length=32, description="limits of your own: {type: NAME, ...its keys}, NAME registered in the "
                                       "'dpaftg.limits' entry points (docs/safety-testing.md)")

    @model_validator(mode="after")
    def _forces_ordered(self) -> SafetyConfig:
        if not self.force_activation < self.force_limit < self.force_abort:
            raise ValueError(f"force thresholds must be ordered force_activation ({self.force_activation} N) < "
                             f"force_limit ({self.force_limit} N) < force_abort ({self.force_abort} N)")
        return self

    @property
    def accelerations(self) -> tuple[float, ...]:
        """The acceleration limit as given (one value, or one per joint)."""
        acc = self.acceleration_limit
        return acc if isinstance(acc, tuple) else (acc,)
