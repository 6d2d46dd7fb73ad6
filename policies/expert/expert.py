"""The scripted expert: the paper's five phases under the two-rate protocol, reacting to force.

It sees what a human demonstrator sees: the observations (joints, wrench, gripper) and the workpiece's
geometry and pose (``SlowObservation.context``: outline, edge points, which edges have visibly lifted), never
the hidden bond strengths. ``plan`` (5 Hz) runs the phase machine and chooses the segment's target and
primitive; ``act`` (60 Hz) turns them into joint velocities through differential IK, with the oscillation and
the force reaction (regulating the contact on the substrate, backing off on spikes) closed at the fast rate.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pinocchio as pin

from dpaftg_ctrl.config.cell import CellConfig
from dpaftg_ctrl.policies.expert.cartesian import CartesianController, gripper_rotation, tool_rotation, unit
from dpaftg_ctrl.policies.expert.glide import glide_point, glide_rotation
from dpaftg_ctrl.policies.expert.landing import entry_standoff
from dpaftg_ctrl.policies.expert.strategy import Strategy, drawn, sample_strategy
from dpaftg_ctrl.policy import Plan, Policy, PolicyRequirements
from dpaftg_ctrl.robot_model import RobotModel
from dpaftg_ctrl.types import Action, FastObservation, GripperCommand, SlowObservation

__all__ = ["PHASE_NAMES", "ScriptedExpert"]

PHASE_NAMES = ["approach", "chiseling", "gripper_approach", "chisel_and_peel", "separation"]
APPROACH, CHISELING, GRIPPER_APPROACH, CHISEL_AND_PEEL, SEPARATION = range(5)
GRIP_FORCE = 110.0  # N (at 60 N, 2 mu F = 96 N: the peel slipped out of the grasp in most episodes)
HOLD_AFTER_GRASP = 0.3  # s: let the grasp settle before peeling
# gripper_tcp above the substrate while grasping: finger tips (10 mm below the TCP) ~5 mm above the sheet top,
# under the curled-up edge (at 14 mm the inner finger pressed the sheet down with 100-160 N: tracking aborts)
GRASP_HEIGHT = 0.019
PEEL_TIME = 8.0  # s for the whole peel stroke (at 5 s the load on the grasp spiked past its friction limit)
PEEL_LIFT = 0.06  # m the held edge rises over the peel
# the peel swings the held edge up about the far side of the sheet, where the last magnets hold it (a stroke
# straight inward pushed the plate against them: 80 N on the grasp, the gripper arm's wrist bent 0.15 rad)
CHISEL_TIMEOUT = 14.0  # s of chiseling after which the gripper tries with what has lifted (>= 2 edges)
BAND_FACING = 0.6  # the chisel works edges whose outward normal faces the chisel arm this much (cos)
WRIST_BACK = 0.15  # m: the chisel arm's wrist sits about this far behind the blade, along the heading
BAND_REACH = (0.50, 0.66)  # m from the chisel arm's base to that wrist point: nearer folds the elbow into its
#                            limit, farther needs the wrist to flip (measured on the square's and octagon's edges)
RETRACT_TIME = 0.35  # s backing out of an edge before travelling to the next
RETRACT_SPEED = 0.04  # m/s (below the 0.08 m/s of a tool slip)
FLAP_TIMEOUT = 5.0  # s on one edge without a release: move on to the next one, come back later
CLEAR_WAIT = 1.0  # s of the chisel arm's swing home before the gripper comes down
CLEAR_HEIGHT = 0.05  # m above the substrate before the chisel arm swings back to its home posture
# the blade glides from one edge to the next along a smoothstep over the whole move, instead of jumping its
# target there (a 3-4 cm step at the position gain's speed cap is a 0.2 s burst at 0.2 m/s: one planner window
# out of ~15 per edge, which a 16-code skill book merged with stationary chiseling; docs/learning.md)
GLIDE_SPEED = 0.08  # m/s mean (peak 1.5x): a long move, round a corner or across the band, takes longer
# Strategy.approach "glide": the approach from home glides too, position and orientation along one smoothstep
# to the point above the first edge. Pulled by the pose gains ("pull", the default), the tool turns 87 deg in
# 0.7 s at up to 1.9 rad/s a joint, and a learned pi_motion, replaying the mean of such windows, arrived 8 deg
# off in yaw and 4.5 deg in roll on every episode, its blade on one corner, short of the edge
# (docs/learning.md, fifth round)
APPROACH_SPEED = 0.2  # m/s mean
APPROACH_TURN = 0.9  # rad/s mean
APPROACH_HOVER = 0.02  # m above the substrate at the end of the glide, before the descent
APPROACH_DESCENT = 1.2  # s from the hover height down to the substrate


def _xyz(xy: np.ndarray, z: float) -> np.ndarray:
    """A world point from a point of the substrate plane and a height (np.r_ costs ~10 us a call)."""
    return np.array((xy[0], xy[1], z), dtype=np.float64)


class ScriptedExpert(Policy):
    name = "expert"
    phase_names = PHASE_NAMES

    def __init__(self, cell: CellConfig, strategy: Strategy | None = None, *, cameras: bool = False,
                 **overrides: Any) -> None:
        """``cameras``: ask for every camera at the planner rate (so that demonstrations record images; the
        expert itself does not look at them)."""
        if not cell.force_sensors or not cell.grippers:
            raise ValueError("the scripted expert needs a force sensor (chisel arm) and a gripper in the cell")
        self.cell = cell
        self.chisel_arm = cell.force_sensors[0].robot
        self.gripper_arm = cell.grippers[0].robot
        self.sensor = cell.force_sensors[0].name
        self.sensor_frame = cell.force_sensors[0].frame
        self.gripper = cell.grippers[0].name
        self.fixed_strategy = strategy
        self.cameras = tuple(c.name for c in cell.cameras) if cameras else ()
        self.overrides = overrides
        self.dt = 1.0 / cell.rates.control_hz
        self.models = {}
        self.ctl = {}
        for rc in cell.robots:
            model = RobotModel(rc.base_pose.matrix(), rc.model)
            q_home = np.array(rc.initial_q if rc.initial_q is not None else np.zeros(model.dof))
            self.models[rc.name] = model
            frame = "chisel_tip" if rc.name == self.chisel_arm else "gripper_tcp"
            self.ctl[rc.name] = CartesianController(model, frame, q_home)
        acc = cell.safety.acceleration_limit
        self.acc_max = 0.8 * (min(acc) if isinstance(acc, tuple) else float(acc))
        self.reset(0)

    @property
    def requirements(self) -> PolicyRequirements:
        return PolicyRequirements(cameras=self.cameras, needs_context=True, history_steps=1)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self.strategy = self.fixed_strategy or sample_strategy(self.rng, **self.overrides)
        if self.overrides and self.fixed_strategy is not None:
            self.strategy = replace(self.fixed_strategy, **drawn(self.overrides, self.rng))
        self.primitive = self.strategy.primitive
        self.phase = APPROACH
        self.ctx: dict[str, Any] | None = None
        self.t_phase = 0.0
        self.t = 0.0
        self.bias: np.ndarray | None = None
        self.bias_n = 0
        self.bias_acc = np.zeros(3)
        self.flap: int | None = None
        self.grasp_flap: int | None = None
        self.depth = -0.008  # chisel insertion along the heading, from the edge (negative: outside)
        self.z_off = 0.012  # chisel tip above the substrate
        self.heading: np.ndarray | None = None
        self.pry = 0.0
        self.done_flaps: list[int] = []
        self.moving = 0.0  # time left sliding to the next flap
        self.glide: tuple[np.ndarray, float | None] | None = None  # (tip target where the move began, duration)
        self.grip_width = 0.085
        self.grip_t = 0.0
        self.peel = 0.0
        self.regrasps = 0
        self.last_force = np.zeros(3)
        self.prev_cmd: dict[str, np.ndarray] = {}
        self.sequence: list[int] | None = None
        self.clear = False  # the chisel is getting out of the way for good
        self.t_grip = 0.0  # time since the gripper started its approach (once the chisel is clear)
        self.t_clear = 0.0  # time since the chisel arm started swinging back home
        self.t_flap = 0.0  # when the chisel started on its current edge
        self.retract_t = 0.0  # time left backing out of the edge just left
        self.grasp_frame: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.approach_glide: tuple[np.ndarray, np.ndarray, float] | None = None  # (start pos, start rot, s)
        self.peel_lever = 0.15
        self.next_depth = -0.006
        self.entry_standoff = self.strategy.standoff

    # -- slow loop: the phase machine -------------------------------------------------------------
    def plan(self, slow_obs: SlowObservation) -> Plan:
        ctx = dict(slow_obs.context)
        if not ctx:
            raise RuntimeError("the scripted expert needs the task context (a simulated cell provides it)")
        self.ctx = ctx
        flaps = ctx["flaps"]
        if self.flap is None:
            self.flap = self._first_flap(flaps)
            self.heading = -np.array(flaps[self.flap]["normal"])
            sim = self.cell.simulation
            self.entry_standoff = entry_standoff(self.strategy, ctx, flaps[self.flap],
                                                 sim.substrate_center[:2] if sim is not None else None)
        lifted = [f["lifted"] for f in flaps]
        n = len(flaps)
        if self.sequence is None:
            self.sequence = self._chisel_sequence(flaps)
        if self.phase == CHISELING:
            band_done = all(lifted[i] for i in self.sequence)
            if band_done or (self.t_phase > CHISEL_TIMEOUT and sum(lifted) >= 2):
                self._set_phase(GRIPPER_APPROACH)  # the chisel clears out, then the gripper comes in
                self.clear = True
        if self.phase == GRIPPER_APPROACH and self.t_grip <= 0.0:
            self.grasp_flap = self._grasp_candidate(lifted)  # still above the sheet: the best edge so far
        elif self.phase == CHISEL_AND_PEEL and (sum(lifted) >= n - 1 or self.peel >= 1.0):
            self._set_phase(SEPARATION)
        stuck = self.phase == CHISELING and self.t - self.t_flap > FLAP_TIMEOUT
        if self.phase == CHISELING and (lifted[self.flap] or stuck) and self.moving <= 0:
            self._next_flap(flaps)
            if self.rng.random() < self.strategy.switch_prob:  # a new segment, maybe a new primitive
                self.primitive = "lever_pry" if self.primitive == "oscillate_forward" else "oscillate_forward"
        return Plan(slow_obs.stamp, np.array([float(self.phase), float(self.flap)]),
                    {"phase": self.phase, "primitive": self.primitive, "skill": -1})

    def _set_phase(self, phase: int) -> None:
        self.phase = phase
        self.t_phase = 0.0

    def _first_flap(self, flaps: list[dict]) -> int:
        facing = [float(np.dot(f["normal"], [0.0, -1.0])) for f in flaps]
        best = max(facing)
        candidates = [i for i, v in enumerate(facing) if v > best - 0.05]
        mid = np.mean([flaps[i]["edge_point"][0] for i in candidates])
        return min(candidates, key=lambda i: abs(flaps[i]["edge_point"][0] - mid))

    def _entry_pausing(self) -> bool:
        """Held still at the landing (``Strategy.entry_pause``): chiseling, on the first edge, not yet long."""
        return self.phase == CHISELING and not self.done_flaps and self.t - self.t_flap < self.strategy.entry_pause

    def _chisel_sequence(self, flaps: list[dict]) -> list[int]:
        """The flaps the chisel works, in order: from the first flap onward in the strategy's direction to the
        end of the band the chisel arm reaches (edges facing it, not so near that the elbow folds into its
        limit), then from the first flap's other side the other way."""
        base = self.models[self.chisel_arm].base[:2, 3]
        n = len(flaps)

        def in_band(i: int) -> bool:
            f = flaps[i]
            facing = float(np.dot(f["normal"], [0.0, -1.0]))
            wrist = np.array(f["edge_point"]) + np.array(f["normal"]) * WRIST_BACK  # behind the blade
            reach = float(np.linalg.norm(wrist - base))
            return facing >= BAND_FACING and BAND_REACH[0] <= reach <= BAND_REACH[1]

        first = self.flap
        seq = [first]
        for d in (self.strategy.direction, -self.strategy.direction):
            i = (first + d) % n
            while in_band(i) and i not in seq:
                seq.append(i)
                i = (i + d) % n
        return seq

    def _next_flap(self, flaps: list[dict]) -> None:
        self.t_flap = self.t
        if self.flap not in self.done_flaps:
            self.done_flaps.append(self.flap)
        remaining = [i for i in self.sequence if not flaps[i]["lifted"]]
        fresh = [i for i in remaining if i not in self.done_flaps]
        if not remaining:
            return
        nxt = (fresh or [i for i in remaining if i != self.flap] or remaining)[0]
        if nxt == self.flap:
            return
        new_heading = -np.array(flaps[nxt]["normal"])
        self.prev_edge = np.array(flaps[self.flap]["edge_point"])  # back out of this edge first
        self.prev_heading = self.heading.copy()
        self.retract_t = RETRACT_TIME
        turn = math.degrees(math.acos(float(np.clip(np.dot(new_heading, self.heading), -1, 1))))
        self.corner = turn > 15.0
        self.flap = nxt
        self.moving = 0.6 if not self.corner else (1.0 if self.strategy.corner == "pivot" else 0.8)
        self.next_depth = -0.006 if not self.corner or self.strategy.corner == "sweep" else -0.015
        self.target_heading = new_heading
        if not self.corner or self.strategy.corner == "pivot":
            self.heading = new_heading

    def _grasp_candidate(self, lifted: list[bool]) -> int:
        """A released flap of the chiseled band (the chisel has cleared out), the one nearest the band's middle
        edge: peeling off-centre twists the held sheet against the wrist (tracking aborts on the triangle)."""
        n = len(lifted)
        flaps = self.ctx["flaps"]
        middle = np.array(flaps[self.sequence[0] if self.sequence else self.flap]["edge_point"])
        options = [i for i in (self.sequence or []) if lifted[i]] or [i for i in range(n) if lifted[i]] or [self.flap]
        return min(options, key=lambda i: float(np.linalg.norm(np.array(flaps[i]["edge_point"]) - middle)))

    def _peel_target(self, edge: np.ndarray, normal: np.ndarray, surface: float, peel: float) -> np.ndarray:
        """Where the gripper holds the edge at ``peel`` (0..1): turned up about the far side of the sheet, a
        lever L away, by the angle that lifts it ``PEEL_LIFT``: L (1 - cos a) inward, L sin a up."""
        lever = self.peel_lever
        angle = math.asin(min(PEEL_LIFT / lever, 1.0)) * peel
        inward = 0.004 + lever * (1.0 - math.cos(angle))
        return _xyz(edge - normal * inward, surface + GRASP_HEIGHT + lever * math.sin(angle))

    def _peel_lever(self, edge: np.ndarray, normal: np.ndarray) -> float:
        """Distance from the held edge to the far side of the sheet (its farthest vertex along the inward
        normal, less the magnets' inset): the line the sheet turns about when the held edge is lifted."""
        poly = np.asarray(self.ctx["polygon"], dtype=np.float64)
        reach = float(np.max((edge[None, :] - poly) @ normal[:2]))
        return max(reach - 0.008, 2 * PEEL_LIFT)

    # -- fast loop --------------------------------------------------------------------------------
    def act(self, plan: Plan | None, fast_obs: FastObservation) -> Action:
        self.t += self.dt
        self.t_phase += self.dt
        q_c = fast_obs.joints[self.chisel_arm].q
        q_g = fast_obs.joints[self.gripper_arm].q
        force = self._contact_force(q_c, fast_obs)
        self.last_force = force
        if self.ctx is None or self.flap is None:
            zero = {self.chisel_arm: np.zeros(len(q_c)), self.gripper_arm: np.zeros(len(q_g))}
            return Action(zero, {self.gripper: GripperCommand(self.grip_width, GRIP_FORCE)})
        qd_c = self._limit(self.chisel_arm, self._chisel(q_c, force))
        qd_g = self._limit(self.gripper_arm, self._gripper(q_g, fast_obs))
        return Action({self.chisel_arm: qd_c, self.gripper_arm: qd_g},
                      {self.gripper: GripperCommand(self.grip_width, GRIP_FORCE)})

    def _limit(self, arm: str, qd: np.ndarray) -> np.ndarray:
        """Keep within 80 % of the shield's acceleration limit, so that it shapes nothing the expert does."""
        prev = self.prev_cmd.get(arm)
        if prev is None:
            prev = np.zeros_like(qd)
        step = self.acc_max * self.dt
        change = qd - prev
        np.minimum(np.maximum(change, -step, out=change), step, out=change)  # np.clip, without its overhead
        out = prev + change
        self.prev_cmd[arm] = out
        return out

    def _contact_force(self, q: np.ndarray, obs: FastObservation) -> np.ndarray:
        """Chisel force in world axes less the tool weight (tared in free space during the approach)."""
        w = obs.wrenches.get(self.sensor)
        if w is None:
            return np.zeros(3)
        f = self.ctl[self.chisel_arm].frame_rotation(q, self.sensor_frame) @ w.force
        if self.bias_n < 20:
            self.bias_acc += f
            self.bias_n += 1
            self.bias = self.bias_acc / self.bias_n
        return f - self.bias

    def _edge_frame(self) -> tuple[np.ndarray, np.ndarray]:
        f = self.ctx["flaps"][self.flap]
        return np.array(f["edge_point"]), -np.array(f["normal"])

    def _chisel(self, q: np.ndarray, force: np.ndarray) -> np.ndarray:
        s = self.strategy
        ctx = self.ctx
        if self.retract_t > 0 and not self.clear:
            # leaving an edge: back out along the old heading, slowly (a blade dragged sideways out of a
            # loaded edge skids off it), then travel to the next one
            self.retract_t -= self.dt
            self.depth = max(self.depth - RETRACT_SPEED * self.dt, -0.006)
            target = _xyz(self.prev_edge + self.prev_heading * self.depth, ctx["surface_z"] + self.z_off)
            if self.retract_t <= 0:
                self.depth = self.next_depth
                self.glide = (target, None)
            rot = tool_rotation(self.prev_heading, math.radians(s.attack_deg) - self.pry)
            return self.ctl[self.chisel_arm].velocities(q, target, rot, max_lin=0.05)
        edge, heading_flap = self._edge_frame()
        if self.moving > 0:
            self.moving -= self.dt
            if s.corner == "sweep" and getattr(self, "corner", False):
                self.heading = unit(self.heading + (self.target_heading - self.heading) * min(1.0, 6 * self.dt))
            if self.moving <= 0:
                self.heading = heading_flap
        heading = self.heading
        surface = ctx["surface_z"]
        attack = math.radians(s.attack_deg)
        f_up = float(force[2])
        f_norm = float(np.linalg.norm(force))
        if self.phase == APPROACH:
            self.depth = -self.entry_standoff
            pose = self.ctl[self.chisel_arm].pose(q)
            if s.approach == "glide":
                qd = self._approach_glide(q, pose, edge + heading * self.depth, surface,
                                          tool_rotation(heading, attack - self.pry))
                if qd is not None:
                    return qd
                assert self.approach_glide is not None
                settled = self.t_phase - self.approach_glide[2] >= APPROACH_DESCENT  # the descent is done
            else:  # pulled by the pose gains: hover, then descend from 1 s on
                self.z_off = max(0.0015, 0.02 - 0.02 * self.t_phase / 1.2) if self.t_phase > 1.0 else 0.02
                settled = self.t_phase > 2.2
            goal = _xyz(edge + heading * self.depth, surface + 0.0015)
            if settled and np.linalg.norm(pose[:3, 3] - goal) < 0.004:
                self._set_phase(CHISELING)
                self.t_flap = self.t
        elif self.clear:
            # clear the way for the gripper: out from under the edge (slowly, so that the blade does not drag
            # the sheet), up, then back to the home posture, away from the sheet and the gripper arm
            self.depth = max(self.depth - 0.03 * self.dt, -0.012)
            if self.depth <= -0.008:
                self.z_off = min(self.z_off + 0.05 * self.dt, CLEAR_HEIGHT)
            if self.z_off >= CLEAR_HEIGHT:
                self.t_clear += self.dt
                qd = 1.5 * (self.ctl[self.chisel_arm].q_home - q)
                return qd * min(1.0, float(np.min(0.3 * self.ctl[self.chisel_arm].qd_max / (np.abs(qd) + 1e-9))))
        elif self.moving > 0:
            self.z_off = min(self.z_off + 0.02 * self.dt, 0.004)
        else:
            # regulate the press on the substrate (admittance on the measured vertical force)
            self.z_off -= self.dt * 0.002 * (s.contact_force - f_up) if s.force_reaction else 0.0005 * self.dt
            self.z_off = float(np.clip(self.z_off, -0.0008, 0.006))
            entered = s.entry_speed is None or self.depth >= 0.6 * s.insert_depth  # in the stroke band
            advance = s.insert_speed if entered else s.entry_speed
            if self._entry_pausing():
                advance = 0.0
            if s.force_reaction and f_norm > s.back_off_force:
                advance = -0.5 * s.insert_speed * (f_norm - s.back_off_force) / 4.0
                if f_norm > s.retreat_force:  # a spike: pull out fast, and up once the gripper is peeling
                    advance = -0.05
                    if self.phase >= GRIPPER_APPROACH:
                        self.z_off = min(self.z_off + 0.02 * self.dt, 0.006)
            if self.depth < s.insert_depth or advance < 0:
                self.depth += advance * self.dt
            if self.primitive == "lever_pry" and self.depth > 0.6 * s.insert_depth:
                self.pry = min(self.pry + math.radians(s.pry_deg) * self.dt / 0.6, math.radians(s.pry_deg))
            else:
                self.pry = max(self.pry - math.radians(20) * self.dt, 0.0)
            if self.depth >= s.insert_depth and self.primitive == "oscillate_forward":
                self.depth = s.insert_depth * 0.6  # step back and go again (a stroke)
        osc = 0.0
        if self.phase in (CHISELING, GRIPPER_APPROACH, CHISEL_AND_PEEL) and self.moving <= 0 \
                and not self._entry_pausing():
            osc = s.osc_amp * math.sin(2 * math.pi * s.osc_hz * self.t)
        target = _xyz(edge + heading * (self.depth + osc), surface + self.z_off + 0.0015 * (self.pry > 0))
        rot = tool_rotation(heading, attack - self.pry)
        if self.moving > 0 and self.glide is not None and not self.clear:
            start, total = self.glide
            if total is None:  # the move's first tick: its length sets its duration
                dist = float(np.linalg.norm(target - start))
                total = self.moving = max(self.moving + self.dt, dist / GLIDE_SPEED)
                self.moving -= self.dt
                self.glide = (start, total)
            target, v_ff = glide_point(start, target, 1.0 - self.moving / total, total)
            return self.ctl[self.chisel_arm].velocities(q, target, rot, v_ff, max_lin=0.2)
        self.glide = None
        v_ff = _xyz(heading * (2 * math.pi * s.osc_hz * s.osc_amp * math.cos(2 * math.pi * s.osc_hz * self.t)),
                    0.0) if osc else None
        return self.ctl[self.chisel_arm].velocities(q, target, rot, v_ff, max_lin=0.2)

    def _approach_glide(self, q: np.ndarray, pose: np.ndarray, above: np.ndarray, surface: float,
                        rot: np.ndarray) -> np.ndarray | None:
        """Strategy.approach "glide": the chisel's velocities along the glide from home to the point above the
        first edge; once it is over, None, with ``z_off`` set on the descent from there to the substrate."""
        hover = _xyz(above, surface + APPROACH_HOVER)
        if self.approach_glide is None:  # the first tick: the move's length and turn set its duration
            turn = float(np.linalg.norm(pin.log3(rot @ pose[:3, :3].T)))
            dist = float(np.linalg.norm(hover - pose[:3, 3]))
            self.approach_glide = (pose[:3, 3].copy(), pose[:3, :3].copy(),
                                   max(1.0, dist / APPROACH_SPEED, turn / APPROACH_TURN))
        start, rot0, total = self.approach_glide
        if self.t_phase < total:
            target, v_ff = glide_point(start, hover, self.t_phase / total, total)
            target_rot, w_ff = glide_rotation(rot0, rot, self.t_phase / total, total)
            return self.ctl[self.chisel_arm].velocities(q, target, target_rot, v_ff, max_lin=0.2, w_ff=w_ff)
        down = min(1.0, (self.t_phase - total) / APPROACH_DESCENT)
        self.z_off = APPROACH_HOVER + (0.0015 - APPROACH_HOVER) * down
        return None

    def _gripper(self, q: np.ndarray, obs: FastObservation) -> np.ndarray:
        ctl = self.ctl[self.gripper_arm]
        ctx = self.ctx
        surface = ctx["surface_z"]
        gstate = obs.grippers.get(self.gripper)
        grasped = bool(gstate.grasped) if gstate is not None else False
        if self.phase < GRIPPER_APPROACH or self.grasp_flap is None:  # wait, ready above the sheet
            centre = np.array(ctx["center"])
            ready = _xyz(centre + np.array([0.0, 0.17]), surface + 0.20)  # clear of the chisel arm
            return ctl.velocities(q, ready, gripper_rotation(np.array([0.0, 1.0])), max_lin=0.15)
        f = ctx["flaps"][self.grasp_flap]
        edge, normal = np.array(f["edge_point"]), np.array(f["normal"])
        rot = gripper_rotation(normal, near=ctl.pose(q)[:3, 1])
        if self.phase == GRIPPER_APPROACH:
            self.grip_width = 0.04
            if self.t_clear < CLEAR_WAIT:  # the chisel arm is still on its way out: wait above the sheet
                centre = np.array(ctx["center"])
                ready = _xyz(centre + np.array([0.0, 0.17]), surface + 0.20)
                return ctl.velocities(q, ready, gripper_rotation(np.array([0.0, 1.0])), max_lin=0.15)
            self.t_grip += self.dt
            if self.t_grip < 1.8:
                target = _xyz(edge, surface + 0.06)
            elif self.t_grip < 3.3:  # straddle the curled-up edge: one finger outside, one over the flap
                target = _xyz(edge - normal * 0.004, surface + GRASP_HEIGHT)
            else:
                target = _xyz(edge - normal * 0.004, surface + GRASP_HEIGHT)
                self.grip_width = 0.0
                if grasped:
                    self._set_phase(CHISEL_AND_PEEL)
                    self.grasp_frame = (edge, normal, rot)  # peel from where it was taken: following the
                    self.peel_lever = self._peel_lever(edge, normal)
                    # held sheet's own pose would twist the wrist against it (tracking aborts)
                elif self.t_grip > 4.8:  # the grasp did not take: open and try again
                    self.regrasps += 1
                    self.t_grip = 1.7
            return ctl.velocities(q, target, rot, max_lin=0.15)
        if self.grasp_frame is not None and self.phase >= CHISEL_AND_PEEL:
            edge, normal, rot = self.grasp_frame
        if self.phase == CHISEL_AND_PEEL:
            self.grip_width = 0.0
            if self.t_phase > HOLD_AFTER_GRASP:
                self.peel = min(self.peel + self.dt / PEEL_TIME, 1.0)
            if not grasped and self.peel > 0.05:
                self._set_phase(GRIPPER_APPROACH)  # slipped: re-grasp
                self.peel = 0.0
                self.t_grip = 1.7
            target = self._peel_target(edge, normal, surface, self.peel)
            return ctl.velocities(q, target, rot, max_lin=0.08)
        # separation: lift the sheet clear (re-grasp if it was lost)
        if not grasped:
            self._set_phase(GRIPPER_APPROACH)
            self.peel = 0.0
            self.t_grip = 1.7
            return np.zeros(len(q))
        pose = ctl.pose(q)
        if self.t_phase < 0.6:
            return ctl.velocities(q, pose[:3, 3], rot, max_lin=0.05)
        target = _xyz(pose[:3, 3][:2], min(pose[2, 3] + 0.05, surface + 0.14))
        return ctl.velocities(q, target, rot, max_lin=0.08)

