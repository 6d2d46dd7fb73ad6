"""What the cell senses of the task: the chisel's F/T load, and the workpiece as a demonstrator sees it.

The chisel is a body of its own (so that its wedge keeps collision margin 0) on a JOINT_FIXED constraint at
the arm's ``ft_sensor`` link. The constraint's load, the load the tool puts on the flange in world axes (at
rest, the tool's weight), is the F/T reading: one sample per physics step, kept in ``history`` for the
native-rate recorder, rotated into the sensor frame with the flange's rotation when read.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from dpaftg_ctrl.drivers.sim.arms import Arms
from dpaftg_ctrl.drivers.sim.bodies import GRAVITY, build_chisel
from dpaftg_ctrl.drivers.sim.client import PhysicsClient
from dpaftg_ctrl.drivers.sim.sheet import Sheet, rot_z

__all__ = ["ChiselSim", "task_context"]


class ChiselSim:
    """The chisel on its arm and the F/T between them."""

    def __init__(self, c: PhysicsClient, arms: Arms, arm: str, history: int) -> None:
        """``history``: how many physics steps of samples to keep."""
        self.c, self.arms, self.arm = c, arms, arm
        self.history: deque[tuple[int, tuple[float, ...]]] = deque(maxlen=history)  # (step, flange load)
        self.wrench_world = np.zeros(6)  # the newest flange load, world axes, noise-free
        self.force_world = self.wrench_world[:3]

    def attach(self) -> None:
        """Build the chisel on its arm (in a freshly reset scene)."""
        tool = build_chisel(self.c)
        self.body, self.mass, self.tip_in_body = tool.body, tool.mass, tool.tip_in_body
        self.weight = np.array([0.0, 0.0, -self.mass * GRAVITY])  # its load on the F/T, world axes
        self.constraint = self.arms.attach_tool(self.arm, "ft_sensor", self.body, self.mass)
        self.link = self.arms[self.arm].links["ft_sensor"]

    def reset(self) -> None:
        """The chisel back at its flange, at rest, no samples kept."""
        self.arms.place_tool(self.arm, "ft_sensor", self.body)
        self.history.clear()

    def read(self) -> None:
        """The newest flange load from the constraint."""
        self.wrench_world = np.array(self.c.getConstraintState(self.constraint)[0:6])
        self.force_world = self.wrench_world[:3]

    def sample(self, step: int) -> tuple[float, float, float]:
        """Physics step ``step``'s sample into the history; returns its contact force (world axes): the flange
        load less the tool's weight (the plain version of what the physics loop does, see loop.py)."""
        ft = self.c.getConstraintState(self.constraint)
        self.history.append((step, ft))
        return ft[0], ft[1], ft[2] + self.mass * GRAVITY

    def end_tick(self) -> None:
        """The tick's last sample is the newest load."""
        self.wrench_world = np.array(self.history[-1][1][0:6])
        self.force_world = self.wrench_world[:3]

    def rotation(self) -> np.ndarray:
        """world <- sensor, of the flange now."""
        orn = self.c.getLinkState(self.arms[self.arm].body, self.link)[5]
        return np.array(self.c.getMatrixFromQuaternion(orn)).reshape(3, 3)

    def sensor_frame(self) -> np.ndarray:
        """The newest noise-free wrench in the sensor frame [f; tau]."""
        rot = self.rotation()
        return np.concatenate([rot.T @ self.wrench_world[:3], rot.T @ self.wrench_world[3:]])

    def contact_force(self) -> np.ndarray:
        """External (contact) force on the chisel, world axes: the newest load less the tool's weight."""
        return self.force_world - self.weight


def task_context(sheet: Sheet, *, grasped: bool, time: float) -> dict[str, Any]:
    """The workpiece as a human demonstrator sees it: geometry where the sheet lies now (it can shift once its
    magnets have let go), which edges have visibly lifted; never the bond strengths."""
    pos, yaw = sheet.pose()
    rot = rot_z(yaw)
    origin = pos[:2]
    poly = (sheet.layout.polygon @ rot.T) + origin
    flaps = []
    for i, flap in enumerate(sheet.layout.flaps):
        edge = origin + rot @ flap.edge_point
        flaps.append({"edge_point": edge.tolist(), "normal": (rot @ flap.normal).tolist(),
                      "magnet": (origin + rot @ flap.magnet).tolist(), "s": flap.s,
                      "lifted": not bool(sheet.bonds.held[i])})
    wp = sheet.workpiece
    return {
        "shape": wp.name, "polygon": poly.tolist(), "center": origin.tolist(), "yaw": yaw, "scale": sheet.draw.scale,
        "surface_z": sheet.surface_z, "sheet_bottom_z": sheet.surface_z + wp.sheet.standoff,
        "sheet_thickness": wp.sheet.collision_thickness, "flap_width": wp.sheet.flap_width,
        "bond_count": len(sheet.bonds), "flaps": flaps, "sheet_lift": float(pos[2] - sheet.rest_z),
        "grasped": grasped, "time": time,
    }
