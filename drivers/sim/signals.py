"""Task signals of the simulated cell, updated once per control period: what the metrics need.

Chisel-tip gouging of the substrate, tool slip off the sheet edge, gripper slip, joint-limit contact, bond
releases, sheet lift and separation. Each is both a current value and, where it is an event, an entry in
``events`` (time-stamped dicts), so that an episode record can be scored afterwards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["TaskSignals"]

SLIP_FORCE = 6.0  # N: the chisel was loading the sheet edge ...
SLIP_SPEED = 0.08  # m/s: ... and its tip shot sideways along the edge when contact was lost
RELEASE_GRACE = 0.06  # s: contact lost this soon after a bond release is the sheet giving way, not a slip
LIMIT_MARGIN = 0.005  # rad from a joint limit counts as joint-limit contact


@dataclass
class TaskSignals:
    t: float = 0.0
    force_world: np.ndarray = field(default_factory=lambda: np.zeros(3))
    force_peak_tick: float = 0.0
    force_peak_vec: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gouge_force: float = 0.0
    tip_depth: float = 0.0
    gouging: bool = False
    chisel_on_sheet: bool = False
    at_joint_limit: list[str] = field(default_factory=list)
    released: int = 0
    bond_count: int = 0
    sheet_lift: float = 0.0
    separated: bool = False
    grasped: bool = False
    grip_load: float = 0.0
    events: list[dict[str, Any]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    _last_release_t: float = -1e9
    _prev_on_sheet_force: float = 0.0
    _prev_tip: np.ndarray | None = None
    _gouge_active: bool = False
    _limit_active: bool = False
    _limit_cache: dict[tuple[int, int, int], tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, repr=False)

    def event(self, t: float, kind: str, **data: Any) -> None:
        self.events.append({"t": round(float(t), 6), "kind": kind, **data})
        self.counts[kind] = self.counts.get(kind, 0) + 1
        if kind == "bond_release":
            self._last_release_t = t

    def update(self, world: Any, tick_peak: float, peak_vec: np.ndarray | None = None) -> None:
        c = world.c
        sheet, chisel, gripper = world.sheet, world.chisel, world.gripper
        self.t = world.time
        self.force_world = chisel.contact_force() if chisel is not None else np.zeros(3)
        self.force_peak_tick = tick_peak
        self.force_peak_vec = self.force_world if peak_vec is None else peak_vec
        self.bond_count = len(sheet.bonds)
        self.released = sheet.bonds.released
        self.sheet_lift = sheet.lift_now()
        self.grasped = gripper is not None and gripper.holding
        if gripper is not None:
            self.grip_load = gripper.load
        self.separated = (self.released == self.bond_count and self.sheet_lift > world.sim.separated_height
                          and self.grasped)  # held by the gripper: a sheet flung off is no separation
        if chisel is not None:
            self._update_chisel(world, c)
        limits = []
        for name, arm in world.arms.items():
            low, high = self._limit_bands(arm)
            if np.count_nonzero(arm.q <= low) or np.count_nonzero(arm.q >= high):
                limits.append(name)
        self.at_joint_limit = limits
        if limits and not self._limit_active:
            self.event(self.t, "joint_limit", robots=limits)
        self._limit_active = bool(limits)

    def _limit_bands(self, arm: Any) -> tuple[np.ndarray, np.ndarray]:
        """The joint angles that count as at a limit (at or below the first, at or above the second), made once
        per arm and limits."""
        lim = arm.model.limits
        key = (id(arm), id(lim.q_min), id(lim.q_max))
        bands = self._limit_cache.get(key)
        if bands is None:
            bands = (lim.q_min + LIMIT_MARGIN, lim.q_max - LIMIT_MARGIN)
            self._limit_cache[key] = bands
        return bands

    def _update_chisel(self, world: Any, c: Any) -> None:
        body = world.chisel.body
        pts = c.getContactPoints(body, world.substrate)
        self.gouge_force = float(sum(pt[9] for pt in pts))
        pos, orn = c.getBasePositionAndOrientation(body)
        rot = np.array(c.getMatrixFromQuaternion(orn)).reshape(3, 3)
        tip = np.array(pos) + rot @ world.chisel.tip_in_body
        self.tip_depth = float(world.surface_z - tip[2])
        self.gouging = self.gouge_force > world.sim.gouge_force or self.tip_depth > world.sim.gouge_depth
        if self.gouging and not self._gouge_active:
            self.event(self.t, "gouge", force=round(self.gouge_force, 2), depth=round(self.tip_depth, 5))
        self._gouge_active = self.gouging
        on_sheet = bool(c.getContactPoints(body, world.sheet.body))
        f = self.force_world
        force = math.sqrt(f.dot(f))
        if self._prev_tip is not None and self.chisel_on_sheet and not on_sheet:
            speed = float(np.linalg.norm((tip - self._prev_tip)[:2])) / max(world.h, 1e-9)
            speed /= max(1, round((1 / world.cfg.rates.control_hz) / world.h))
            recent_release = self.t - self._last_release_t < RELEASE_GRACE
            if self._prev_on_sheet_force > SLIP_FORCE and speed > SLIP_SPEED and not recent_release:
                self.event(self.t, "tool_slip", force=round(self._prev_on_sheet_force, 2), speed=round(speed, 3))
        self.chisel_on_sheet = on_sheet
        self._prev_on_sheet_force = force if on_sheet else 0.0
        self._prev_tip = tip
        self.tip = tip

    def summary(self) -> dict[str, Any]:
        return {"released": self.released, "bond_count": self.bond_count, "separated": self.separated,
                "sheet_lift": round(self.sheet_lift, 5), "counts": dict(self.counts)}
