"""The four simulated devices (type ``pybullet``), all living in the cell's one :class:`PybulletWorld`.

Samples are made lazily from the world's state of the newest physics step (one object per step, so two reads
without a step return the same object); a device reports nothing until the world has stepped after its
``connect()``. Cameras render only when read, and at most once per physics step. While a recorder captures,
every sample made goes to the device's sample queue (robots and grippers make one per control tick, at the
world's sampling; cameras one per render); the F/T sensor drains its native rate from the world's per-step
log instead.
"""

from __future__ import annotations

import contextlib
import math
from typing import Any

import numpy as np
import pybullet as p

from dpaftg_ctrl.devices import Camera, DeviceContext, ForceSensor, Gripper, Robot
from dpaftg_ctrl.drivers.sim.config import (
    PybulletCameraConfig,
    PybulletForceSensorConfig,
    PybulletGripperConfig,
    PybulletRobotConfig,
)
from dpaftg_ctrl.drivers.sim.disturbance import JointOffset, PressOffset
from dpaftg_ctrl.drivers.sim.world import PybulletWorld, get_world
from dpaftg_ctrl.robot_model import RobotModel
from dpaftg_ctrl.types import Frame, GripperCommand, GripperState, Intrinsics, JointState, Wrench

__all__ = ["PybulletCamera", "PybulletForceSensor", "PybulletGripper", "PybulletRobot"]


class _WorldDevice:
    """Mix-in: the world, and the step at which the device was opened."""

    world: PybulletWorld
    _open_step: int = -1
    _cache_step: tuple[int, int] = (-1, -1)  # (world.sample_epoch, step) of the cached sample
    _cache: Any = None

    def _fresh(self) -> bool:
        return self.world.step_count > self._open_step

    def _cached(self, make: Any) -> Any:
        if not self._fresh():
            return None
        key = (self.world.sample_epoch, self.world.step_count)
        if self._cache_step != key:
            self._cache = make()
            self._cache_step = key
            self.samples.put(self._cache)  # type: ignore[attr-defined]
        return self._cache

    # A real device measures on its own clock whether or not anyone reads; so do these (cameras excepted:
    # they render only when read). The control tick's read is then the mailbox read it is on hardware, and
    # the cost of making the sample is counted with the simulation that produces it.
    def _start_sampling(self) -> None:
        if self._sample_now not in self.world.sample_hooks:
            self.world.sample_hooks.append(self._sample_now)

    def _stop_sampling(self) -> None:
        with contextlib.suppress(ValueError):
            self.world.sample_hooks.remove(self._sample_now)

    def _sample_now(self) -> None:
        self._read()  # type: ignore[attr-defined]


class PybulletRobot(_WorldDevice, Robot):
    """An iiwa 7 under joint impedance tracking its integrated velocity command (torques clipped to limits)."""

    def __init__(self, config: PybulletRobotConfig, context: DeviceContext) -> None:
        self.world = get_world(context)
        if config.name not in self.world.arms:
            raise ValueError(f"robot '{config.name}' is not in the simulated world")
        self.arm = self.world.arms[config.name]
        Robot.__init__(self, config.name, context.clock, self.arm.model.dof, self.arm.qd_max)
        self.config = config
        self.disturbance = self.world.sim.command_disturbance
        self._command_dt = 1.0 / context.cfg.rates.control_hz if context.cfg is not None else 1.0 / 60.0
        self._dist_key: tuple[int, int] | None = None
        self._dist_t = 0.0  # episode time of the next command (s)
        self._joint_offset: JointOffset | None = None
        self._press: PressOffset | None = None
        self._press_model: RobotModel | None = None  # its own: the world's model serves the physics
        chisel = self.world.chisel
        self._pressed = self.disturbance.press_std > 0.0 and chisel is not None and chisel.arm == self.name

    def _open(self) -> None:
        self._open_step = self.world.step_count
        self.world.arms.command_velocity(self.name, np.zeros(self.dof))
        self._start_sampling()

    def _close(self) -> None:
        self._stop_sampling()
        self.world.arms.stop(self.name)

    def _read(self) -> JointState | None:
        arm = self.arm
        return self._cached(lambda: JointState(self.world.time, arm.q, arm.qd, arm.tau,
                                               device_stamp=self.world.time))

    def _command_velocity(self, qd: np.ndarray) -> None:
        if self.disturbance.joint_offset_std > 0.0 or self._pressed:
            qd = self._disturbed(qd)
        self.world.arms.command_velocity(self.name, qd)

    def _disturbed(self, qd: np.ndarray) -> np.ndarray:
        """qd plus the rate of this episode's offsets (one step of each per command), within the velocity
        limits."""
        key = (self.world.episode_seed, self.world.sample_epoch)
        if key != self._dist_key:  # a new episode: its own streams, from zero
            self._new_episode(key)
        t = self._dist_t
        self._dist_t += self._command_dt
        change = np.zeros(self.dof)
        window = self.disturbance.window_s
        if self._joint_offset is not None and (window is None or window[0] <= t < window[1]):
            change += self._joint_offset.step()  # outside the window it stays where it is (zero before it)
        if self._press is not None:
            tip_height = -self.world.current_signals().tip_depth
            change += self._press.step(self.arm.q, tip_height)
        return np.clip(qd + change / self._command_dt, -self.arm.qd_max, self.arm.qd_max)

    def _new_episode(self, key: tuple[int, int]) -> None:
        d = self.disturbance
        arm_index = list(self.world.arms).index(self.name)
        seed = key[0] & 0xFFFFFFFF
        self._joint_offset = (JointOffset(d, self.dof, self._command_dt,
                                          np.random.default_rng([seed, arm_index, 0xD15C]))
                              if d.joint_offset_std > 0.0 else None)
        self._press = None
        if self._pressed:
            if self._press_model is None:
                self._press_model = RobotModel(base=self.arm.model.base, name=self.arm.model.name)
            self._press = PressOffset(d, self._press_model, "chisel_tip", self._command_dt,
                                      np.random.default_rng([seed, arm_index, 0x9E55]))
        self._dist_key = key
        self._dist_t = 0.0

    def _stop(self) -> None:
        self.world.arms.stop(self.name)

    def _state(self) -> str:
        if not self.connected:
            return "closed"
        return "stopping" if self.arm.stopping else "impedance"


class PybulletForceSensor(_WorldDevice, ForceSensor):
    """6-axis F/T between flange and chisel: the fixed joint's load, plus bias and white noise.

    Samples at ``rate_hz`` (a divisor of the physics rate); :meth:`drain` hands every sample since its last
    call to a recorder that stores the native rate.
    """

    def __init__(self, config: PybulletForceSensorConfig, context: DeviceContext) -> None:
        self.world = get_world(context)
        chisel = self.world.chisel
        if chisel is None or chisel.arm != config.robot:
            raise ValueError(f"force sensor '{config.name}': the simulated F/T sits on the chisel arm "
                             f"'{chisel.arm if chisel else None}', not on '{config.robot}'")
        self.chisel = chisel
        ForceSensor.__init__(self, config.name, context.clock)
        self.config = config
        self.bias = np.array(config.bias, dtype=np.float64)
        self.offset = np.zeros(6)
        self.decimation = max(1, round(self.world.sim.physics_hz / config.rate_hz))
        self._rng_epoch = -1
        self.rng = self._episode_rng()
        self.errors.inc("dropped", 0)

    def _open(self) -> None:
        self._open_step = self.world.step_count
        self._drained_step = self.world.step_count
        self._start_sampling()

    def _close(self) -> None:
        self._stop_sampling()

    def _sample_step(self) -> int:
        return self.world.step_count - self.world.step_count % self.decimation

    def _episode_rng(self) -> np.random.Generator:
        """The noise stream of the current episode: from the cell and episode seeds only, so that an
        episode's readings do not depend on the episodes run before it in the same world."""
        self._rng_epoch = self.world.sample_epoch
        return np.random.default_rng([int(self.world.sim.seed) & 0xFFFFFFFF,
                                      int(self.world.episode_seed) & 0xFFFFFFFF, 7919])

    def _make(self, wrench_sensor: np.ndarray, stamp: float) -> Wrench:
        if self._rng_epoch != self.world.sample_epoch:
            self.rng = self._episode_rng()
        noise = np.zeros(6)
        if self.config.noise_std > 0:
            noise[:3] = self.rng.normal(0.0, self.config.noise_std, 3)
            noise[3:] = self.rng.normal(0.0, self.config.noise_std * 0.02, 3)
        v = wrench_sensor + self.bias + noise - self.offset
        return Wrench(stamp, v[:3], v[3:], "ft_sensor", stamp)  # Wrench checks and copies both halves

    def _read(self) -> Wrench | None:
        if self._sample_step() <= self._open_step:
            return None
        step = self._sample_step()
        key = (self.world.sample_epoch, step)
        if self._cache_step != key:
            self._cache = self._make(self.chisel.sensor_frame(), self.world.time_at(step))
            self._cache_step = key
        return self._cache

    def _tare(self) -> None:
        self.offset = self.chisel.sensor_frame() + self.bias

    def _start_capture(self, capacity: int | None) -> None:
        self._drained_step = self.world.step_count
        self.samples.open(capacity)  # the flag, capacity and overflow count: the samples are the world's log

    def _drain(self) -> list[Wrench]:
        """Every sample since the last call (native rate), from the world's per-step log; steps the log no
        longer holds (a drain more than its length late) count as ``capture_overflow``."""
        rot = self.chisel.rotation()
        history = self.chisel.history
        out = []
        if history:
            oldest = history[0][0]
            a, b, d = self._drained_step + 1, min(oldest, self.world.step_count + 1), self.decimation
            if b > a:  # the sample steps (multiples of the decimation) in [a, b)
                self.samples.lost((b - 1) // d - (a - 1) // d)
        for step, sample in history:
            if step <= self._drained_step or step % self.decimation:
                continue
            w = np.asarray(sample[:6], dtype=np.float64)
            sensor = np.concatenate([rot.T @ w[:3], rot.T @ w[3:]])
            out.append(self._make(sensor, self.world.time_at(step)))
        if history:
            self._drained_step = max(self._drained_step, history[-1][0])
        if len(out) > self.samples.capacity:
            self.samples.lost(len(out) - self.samples.capacity)
            out = out[-self.samples.capacity:]
        return out


class PybulletCamera(_WorldDevice, Camera):
    """A pinhole camera rendered with the tiny renderer when read (world- or flange-mounted)."""

    def __init__(self, config: PybulletCameraConfig, context: DeviceContext) -> None:
        self.world = get_world(context)
        Camera.__init__(self, config.name, context.clock, config.width, config.height)
        self.config = config
        if config.mount != "world" and config.mount not in self.world.arms:
            raise ValueError(f"camera '{config.name}': mount '{config.mount}' is not a simulated robot")
        self.pose = config.pose.matrix()
        fy = 0.5 * config.height / math.tan(math.radians(config.fov_deg) / 2)
        self.intrinsics = Intrinsics(config.width, config.height, fy, fy, config.width / 2, config.height / 2)
        self.projection = p.computeProjectionMatrixFOV(config.fov_deg, config.width / config.height, 0.01, 3.0)
        self.frames = 0

    def _open(self) -> None:
        self._open_step = self.world.step_count

    def _close(self) -> None:
        pass

    def camera_pose(self) -> np.ndarray:
        if self.config.mount == "world":
            return self.pose
        arm = self.world.arms[self.config.mount]
        pos, orn = self.world.c.getLinkState(arm.body, arm.links["iiwa_flange"], computeForwardKinematics=True)[4:6]
        mount = np.eye(4)
        mount[:3, :3] = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        mount[:3, 3] = pos
        return mount @ self.pose

    def _render(self) -> Frame:
        pose = self.camera_pose()
        eye = pose[:3, 3]
        forward, down = pose[:3, 2], pose[:3, 1]
        view = p.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), (-down).tolist())
        w, h = self.config.width, self.config.height
        if self.world.sim.render_cameras:
            img = self.world.c.getCameraImage(w, h, view, self.projection, renderer=p.ER_TINY_RENDERER,
                                              flags=p.ER_NO_SEGMENTATION_MASK)
            color = np.asarray(img[2], dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()
        else:
            color = np.zeros((h, w, 3), dtype=np.uint8)
        self.frames += 1
        stamp = self.world.time
        return Frame(stamp, color, self.intrinsics, device_stamp=stamp, frame_number=self.frames)

    def _read(self) -> Frame | None:
        return self._cached(self._render)

    def _latest_stamp(self) -> float | None:
        return self._cache.stamp if self._cache is not None else None


class PybulletGripper(_WorldDevice, Gripper):
    """Parallel fingers under position control with a force limit; the grasp is a friction model."""

    def __init__(self, config: PybulletGripperConfig, context: DeviceContext) -> None:
        self.world = get_world(context)
        gripper = self.world.gripper
        if gripper is None or gripper.arm != config.robot:
            raise ValueError(f"gripper '{config.name}': the simulated gripper sits on "
                             f"'{gripper.arm if gripper else None}', not on '{config.robot}'")
        self.gripper = gripper
        Gripper.__init__(self, config.name, context.clock, config.max_width)
        self.config = config

    def _open(self) -> None:
        self._open_step = self.world.step_count
        self._start_sampling()

    def _close(self) -> None:
        self._stop_sampling()

    def _read(self) -> GripperState | None:
        def make() -> GripperState:
            width, velocity = self.gripper.motion()
            width = min(max(width, 0.0), self.max_width)
            grasped = self.gripper.holding
            force = self.gripper.force_cmd if grasped else 0.0
            return GripperState(self.world.time, width, velocity, force, grasped, device_stamp=self.world.time)

        return self._cached(make)

    def _command(self, cmd: GripperCommand) -> None:
        self.gripper.command(cmd.width, cmd.max_force)

    def _stop(self) -> None:
        self.gripper.command(self.gripper.width(), self.gripper.force_cmd)
