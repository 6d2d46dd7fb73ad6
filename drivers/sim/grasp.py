"""The gripper and its grasp: a palm with two prismatic fingers (position control, force-limited) on an arm's
flange, and a friction model of the grasp.

When both fingers touch the same sheet link while closing, a fixed constraint holds that link in the palm;
it lets go (a gripper slip) once its load exceeds ``2 mu F_grip``. While the sheet is held, gripper and sheet
move as one and their contacts are off (they would only fight the grasp constraint and twist the wrist).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import pybullet as p

from dpaftg_ctrl.drivers.sim.arms import Arms
from dpaftg_ctrl.drivers.sim.bodies import build_gripper
from dpaftg_ctrl.drivers.sim.client import PhysicsClient
from dpaftg_ctrl.drivers.sim.sheet import Sheet

__all__ = ["GRIP_FRICTION", "GripperSim"]

GRIP_FRICTION = 0.8  # pad friction mu
OPENING = 0.002  # m: a width command this much wider than the fingers opens them
CLOSING = 0.0005  # m: the fingers close while the command is this much narrower than they are
IDLE_FORCE = 40.0  # N: the finger force limit before any command


class GripperSim:
    """The gripper on its arm: finger commands, width, the grasp of the sheet."""

    def __init__(self, c: PhysicsClient, arms: Arms, arm: str, max_width: float, max_force: float, *,
                 settle_steps: int, event: Callable[..., None]) -> None:
        """``settle_steps``: physics steps after a grasp before its load counts (the constraint's start-up);
        ``event``: the world's task-event log."""
        self.c, self.arms, self.arm = c, arms, arm
        self.max_width, self.max_force = max_width, max_force
        self.settle_steps, self.event = settle_steps, event
        self.target = 0.0  # the commanded width
        self.force_cmd = IDLE_FORCE  # the commanded grip force (kept from episode to episode)
        self.grasp: int | None = None  # the grasp's constraint while the sheet is held
        self.held_body = -1  # the sheet's body while held
        self.grip_width = 0.0  # the fingers' width when the current grasp was made
        self.capacity = 0.0  # the load the grasp holds
        self.load = 0.0  # its newest load
        self.blocked = False  # after a slip, no new grasp until the fingers open
        self._settle = 0

    @property
    def holding(self) -> bool:
        return self.grasp is not None

    def attach(self) -> None:
        """Build the gripper on its arm (in a freshly reset scene: no grasp)."""
        tool = build_gripper(self.c, self.max_width)
        self.body, self.fingers = tool.body, tool.fingers
        self.constraint = self.arms.attach_tool(self.arm, "iiwa_flange", self.body, tool.mass)
        self.command_fingers(self.max_width, IDLE_FORCE)
        self.grasp = None
        self.grip_width = 0.0  # the fingers' width when the current grasp was made

    def reset(self) -> None:
        """Back at the flange, at rest, fingers open."""
        self.arms.place_tool(self.arm, "iiwa_flange", self.body)
        for j in self.fingers:
            self.c.resetJointState(self.body, j, self.max_width / 2, 0.0)
        self.command_fingers(self.max_width, IDLE_FORCE)
        self.target = self.max_width
        self.blocked = False
        self.load = 0.0

    # -- commands ---------------------------------------------------------------------------------
    def command(self, width: float, max_force: float) -> None:
        """Move the fingers to ``width`` with at most ``max_force``; opening lets go of a grasp.

        While holding, the sheet keeps the fingers at the width they closed on (its contacts with the gripper
        are off, so nothing else would stop them): a command narrower than that squeezes, one wider than it
        by ``OPENING`` opens. Measured from the fingers' own width instead, a held grasp closed through the
        sheet to 0 and a 2 mm wobble of a learned width command let go of it."""
        self.target = float(width)
        self.force_cmd = float(min(max_force, self.max_force))
        held = self.grasp is not None
        if width > (self.grip_width if held else self.width()) + OPENING:
            if held:
                self.release(slip=False)
            self.blocked = False
        self.command_fingers(max(width, self.grip_width) if self.grasp is not None else width, self.force_cmd)

    def command_fingers(self, width: float, force: float) -> None:
        for j in self.fingers:
            self.c.setJointMotorControl2(self.body, j, p.POSITION_CONTROL, targetPosition=width / 2,
                                         force=max(force, 1.0) + 5.0, maxVelocity=0.12)

    def width(self) -> float:
        states = self.c.getJointStates(self.body, list(self.fingers))
        return float(states[0][0] + states[1][0])

    def motion(self) -> tuple[float, float]:
        """(width, opening rate) of the fingers from one read."""
        states = self.c.getJointStates(self.body, list(self.fingers))
        return float(states[0][0] + states[1][0]), float(states[0][1] + states[1][1])

    # -- the grasp --------------------------------------------------------------------------------
    def update(self, sheet: Sheet) -> None:
        """Once per tick: grasp the sheet when both closing fingers touch the same link of it."""
        if self.grasp is not None or self.blocked or self.target > self.width() - CLOSING:
            return
        c = self.c
        links = []
        for f in self.fingers:
            pts = c.getContactPoints(self.body, sheet.body, f)
            links.append({pt[4] for pt in pts if pt[9] > 0.5})
        common = links[0] & links[1]
        if not common:
            return
        link = sorted(common)[0]
        g_pos, g_orn = c.getBasePositionAndOrientation(self.body)
        s_pos, s_orn = (c.getBasePositionAndOrientation(sheet.body) if link < 0
                        else c.getLinkState(sheet.body, link)[0:2])
        inv_pos, inv_orn = c.invertTransform(g_pos, g_orn)
        rel_pos, rel_orn = c.multiplyTransforms(inv_pos, inv_orn, s_pos, s_orn)
        cid = c.createConstraint(self.body, -1, sheet.body, link, p.JOINT_FIXED, [0, 0, 0], rel_pos, [0, 0, 0],
                                 rel_orn, [0, 0, 0, 1])
        c.changeConstraint(cid, maxForce=1e4)
        self.grasp, self.held_body = cid, sheet.body
        self.grip_width = self.width()  # the sheet between the fingers: they close no further
        self.command_fingers(max(self.target, self.grip_width), self.force_cmd)
        self._sheet_collisions(False)
        self.capacity = 2 * GRIP_FRICTION * self.force_cmd
        self._settle = self.settle_steps
        self.event("grasp", link=int(link))

    def check_load(self) -> None:
        """After a physics step while holding: a load over the grasp's capacity is a slip."""
        if self.grasp is None:
            return
        if self._settle > 0:
            self._settle -= 1
            return
        f = self.c.getConstraintState(self.grasp)
        self.load = math.sqrt(f[0] ** 2 + f[1] ** 2 + f[2] ** 2)
        if self.load > self.capacity:
            self.release(slip=True, load=self.load)

    def release(self, slip: bool, load: float = 0.0) -> None:
        if self.grasp is None:
            return
        self.c.removeConstraint(self.grasp)
        self.grasp = None
        self._sheet_collisions(True)
        if slip:
            self.blocked = True
            self.event("gripper_slip", load=round(load, 2))

    def _sheet_collisions(self, enabled: bool) -> None:
        c = self.c
        for j in range(-1, c.getNumJoints(self.body)):
            for k in range(-1, c.getNumJoints(self.held_body)):
                c.setCollisionFilterPair(self.body, self.held_body, j, k, int(enabled))
