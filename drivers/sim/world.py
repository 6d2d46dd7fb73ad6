"""The simulated cell: one PyBullet world shared by the sim devices of a cell, composed of rooms with one
concern each.

- ``arms.Arms``: the iiwa arms under their joint impedance law;
- ``sheet.Sheet``: the workpiece on its magnets, its hinge springs and bond set;
- ``grasp.GripperSim``: the gripper's fingers and the friction model of its grasp;
- ``sensing.ChiselSim``: the chisel and its F/T; ``sensing.task_context``: what a demonstrator sees;
- ``signals.TaskSignals``: what the metrics need, once per tick;
- ``loop``: the substeps of a tick (the tuned loop the world runs, and its plain reference).

Physics runs at ``simulation.physics_hz`` in fixed substeps; :meth:`PybulletWorld.advance` runs one control
tick of them. Every episode rebuilds the scene from scratch. The world offers the runtime its
:class:`~dpaftg_ctrl.world.WorldHooks` through the device context (stepping, episode reset, task context,
hidden parameters for records, task signals), which the runtime reads through ``Cell``.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pybullet as p

from dpaftg_ctrl.clock import SimClock
from dpaftg_ctrl.config.cell_config import CellConfig
from dpaftg_ctrl.devices import DeviceContext
from dpaftg_ctrl.drivers.sim.arms import Arms
from dpaftg_ctrl.drivers.sim.bodies import GRAVITY, build_substrate
from dpaftg_ctrl.drivers.sim.client import PhysicsClient
from dpaftg_ctrl.drivers.sim.grasp import GripperSim
from dpaftg_ctrl.drivers.sim.loop import TickPeak, physics_loop
from dpaftg_ctrl.drivers.sim.sensing import ChiselSim, task_context
from dpaftg_ctrl.drivers.sim.sheet import Sheet, SheetState
from dpaftg_ctrl.drivers.sim.signals import TaskSignals
from dpaftg_ctrl.drivers.sim.workpiece import EpisodeDraw, Workpiece, resolve_workpiece
from dpaftg_ctrl.world import WorldHooks

__all__ = ["PybulletWorld", "get_world"]

log = logging.getLogger(__name__)

SETTLE_TIME = 0.04  # s after a (re)build or a grasp before loads count (constraint start-up transients)
TOOL_SETTLE_TIME = 0.2  # s the arms hold still with their tools before an episode's clock runs
# contact points are made within this distance: the sheet rests 1.5 mm above the substrate, and Bullet's
# default (20 mm) would keep those pairs, and those of the tools near the sheet, in every solve
CONTACT_THRESHOLD = 0.005  # m

InnerLoop = Callable[["PybulletWorld", Any, SheetState, int], TickPeak]


class PybulletWorld:
    """Build with :func:`get_world` from a device context (one world per cell)."""

    def __init__(self, cfg: CellConfig, clock: SimClock, workpiece: Workpiece | None = None) -> None:
        sim = cfg.simulation
        if sim is None:
            raise ValueError(f"cell '{cfg.name}': pybullet devices need a 'simulation' section")
        if not isinstance(clock, SimClock):
            raise TypeError("the PyBullet world needs a SimClock (simulated time)")
        self.cfg, self.sim, self.clock = cfg, sim, clock
        self.workpiece = workpiece if workpiece is not None else resolve_workpiece(None, sim)
        self.h = 1.0 / sim.physics_hz
        self.t0 = clock.now()
        self.step_count = 0
        self.sample_hooks: list[Callable[[], None]] = []  # devices measuring at the end of each advance
        self.sample_epoch = 0  # bumped when the state jumps without a step (a reset): cached samples are void
        self.settle_steps = max(1, round(SETTLE_TIME / self.h))
        self.inner_loop: InnerLoop = physics_loop  # loop.reference_loop gives the same bits, slower
        self.c = PhysicsClient(p.GUI if sim.gui else p.DIRECT)
        robots = [rc for rc in cfg.robots if rc.type == "pybullet"]
        self.arms = Arms(self.c, robots, self.h)
        names = [rc.name for rc in robots]
        chisel_arms = {f.robot for f in cfg.force_sensors if f.type == "pybullet"} | {
            rc.name for rc in robots if rc.tool_frame == "chisel_tip"}
        substeps = max(1, round(sim.physics_hz / cfg.rates.control_hz))
        self.chisel = (ChiselSim(self.c, self.arms, sorted(chisel_arms, key=names.index)[0], history=4 * substeps)
                       if chisel_arms else None)
        grippers = [g for g in cfg.grippers if g.type == "pybullet"]
        self.gripper = (GripperSim(self.c, self.arms, grippers[0].robot, grippers[0].max_width,
                                   grippers[0].max_force, settle_steps=self.settle_steps, event=self.event)
                        if grippers else None)
        self.signals = TaskSignals()
        self.reset_episode(sim.seed)

    @property
    def time(self) -> float:
        return self.time_at(self.step_count)

    def time_at(self, step: int) -> float:
        """The cell time of physics step ``step``."""
        return self.t0 + step * self.h

    def event(self, kind: str, **data: Any) -> None:
        """A task event now (bond release, grasp, slip), for the episode's record."""
        self.signals.event(self.time, kind, **data)

    # -- episodes ---------------------------------------------------------------------------------
    def _build_scene(self) -> None:
        """(Re)build every body from scratch, so that an episode depends on its seed only, not on the
        solver and contact caches left by the episodes before it."""
        c, sim = self.c, self.sim
        c.resetSimulation()
        c.setGravity(0, 0, -GRAVITY)
        c.setPhysicsEngineParameter(fixedTimeStep=self.h, numSolverIterations=sim.solver_iterations,
                                    deterministicOverlappingPairs=1, numSubSteps=0,
                                    contactBreakingThreshold=CONTACT_THRESHOLD)
        self.substrate = build_substrate(c, sim.substrate_center, sim.substrate_size)
        self.surface_z = float(sim.substrate_center[2])
        self.arms.load()
        if self.chisel is not None:
            self.chisel.attach()
        if self.gripper is not None:
            self.gripper.attach()

    def reset_episode(self, seed: int) -> None:
        """New episode: robots home, a new draw of the workpiece (jitter and hidden bond strengths)."""
        self.episode_seed = int(seed)
        self.rng = np.random.default_rng([int(self.sim.seed) & 0xFFFFFFFF, int(seed) & 0xFFFFFFFF])
        self._build_scene()
        self.arms.home()
        if self.chisel is not None:
            self.chisel.reset()
        if self.gripper is not None:
            self.gripper.reset()
        self._settle_tools()
        self.draw: EpisodeDraw = self.workpiece.sample(self.rng)
        self.sheet = Sheet(self.c, self.workpiece, self.draw, substrate=self.substrate,
                           substrate_center=self.sim.substrate_center,
                           arm_bodies=[arm.body for arm in self.arms.values()], h=self.h,
                           settle_steps=self.settle_steps, now=lambda: self.time, event=self.event)
        self.signals = TaskSignals()
        self.sample_epoch += 1

    def _settle_tools(self) -> None:
        """Step the arms holding still before the episode's clock runs: a freshly made tool constraint
        kicks for its first steps (a kN spike on the F/T), which must never reach the safety monitor."""
        n = max(1, round(TOOL_SETTLE_TIME / self.h))
        tick = self.arms.plan_tick(n)
        for k in range(n):
            if tick.blocks:
                self.arms.substep(tick, k)
            self.c.stepSimulation()
        for arm in self.arms.values():
            self.arms.read(arm)
        self.arms.update_dynamics()
        if self.chisel is not None:
            self.chisel.read()

    # -- a control tick ---------------------------------------------------------------------------
    def advance(self, dt: float) -> None:
        """Step physics by ``dt`` (a whole number of substeps) and advance the cell clock with it; then every
        device measures."""
        n = max(1, round(dt / self.h))
        arm_tick = self.arms.plan_tick(n)
        sheet_state = self.sheet.begin_tick(n)
        peak2, peak = self.inner_loop(self, arm_tick, sheet_state, n)
        self.sheet.end_tick()
        if self.chisel is not None:
            self.chisel.end_tick()
        self.clock.set(self.time)
        self.arms.end_tick(arm_tick)
        if self.gripper is not None:
            self.gripper.update(self.sheet)
        self.signals.update(self, math.sqrt(peak2), np.array(peak))
        for hook in self.sample_hooks:
            try:
                hook()
            except Exception as exc:  # the device's next read makes the sample again and reports the error
                log.debug("sample hook %r failed: %s", hook, exc)

    # -- what the policies and the records see ----------------------------------------------------
    def task_context(self) -> dict[str, Any]:
        return task_context(self.sheet, grasped=self.gripper is not None and self.gripper.holding, time=self.time)

    def task_hidden(self) -> dict[str, Any]:
        out = self.draw.hidden()
        out["workpiece"] = self.workpiece.name
        return out

    def current_signals(self) -> TaskSignals:
        """The task signals of the current episode (a new object after each reset)."""
        return self.signals

    def hooks(self) -> WorldHooks:
        """What this world offers the runtime (read through ``Cell``)."""
        return WorldHooks(stepper=self, reset=self.reset_episode, task_context=self.task_context,
                          task_hidden=self.task_hidden, task_signals=self.current_signals)

    def close(self) -> None:
        with contextlib.suppress(Exception):  # already gone
            self.c.disconnect()


def get_world(context: DeviceContext, workpiece: Workpiece | None = None) -> PybulletWorld:
    """The cell's one world, built on first use, shared in ``context.resources``; its hooks offered to the
    runtime (``context.offer_world``)."""

    def build() -> PybulletWorld:
        if context.cfg is None:
            raise ValueError("pybullet devices need the cell config in their DeviceContext")
        if not isinstance(context.clock, SimClock):
            raise TypeError("the PyBullet world needs a SimClock (simulated time)")
        world = PybulletWorld(context.cfg, context.clock, workpiece)
        context.offer_world(world.hooks())
        return world

    return context.shared("pybullet_world", build)
