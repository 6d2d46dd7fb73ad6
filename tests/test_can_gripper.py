"""The CAN gripper driver against the ODrive emulator on python-can's virtual bus: motion, grasp, faults, fuzz."""

from __future__ import annotations

import itertools
import time

import can
import numpy as np
import pytest

from dpaftg_ctrl.clock import WallClock
from dpaftg_ctrl.devices import DeviceContext, DeviceError
from dpaftg_ctrl.drivers.can_gripper.cansimple import AxisState, Cmd, OdriveError, SetInputPos, arbitration_id
from dpaftg_ctrl.drivers.can_gripper.config import CanGripperConfig, WidthCalibration
from dpaftg_ctrl.drivers.can_gripper.emulator import OdriveEmulator
from dpaftg_ctrl.drivers.can_gripper.gripper import CanGripper, WidthMap
from dpaftg_ctrl.types import GripperCommand

_channels = itertools.count()


def wait_until(cond, timeout=2.0, step=0.005):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step)
    return cond()


@pytest.fixture
def channel():
    return f"test-can-{next(_channels)}"


@pytest.fixture
def emulator(channel):
    with OdriveEmulator(channel=channel, node_id=3) as emu:
        yield emu


def make_gripper(channel: str, **kw) -> CanGripper:
    cfg = CanGripperConfig(name="gripper", robot="arm", interface="virtual", channel=channel, node_id=3, **kw)
    return CanGripper(cfg, DeviceContext(clock=WallClock()))


def test_width_map_is_the_calibrated_line():
    m = WidthMap(WidthCalibration(open_position=2.0, closed_position=-6.0), 0.08)
    assert m.position(0.08) == pytest.approx(2.0) and m.position(0.0) == pytest.approx(-6.0)
    assert m.width(m.position(0.031)) == pytest.approx(0.031)
    assert m.width_rate(1.0) == pytest.approx(0.01)
    with pytest.raises(ValueError, match="must differ"):
        WidthCalibration(open_position=1.0, closed_position=1.0)


def test_connect_arms_the_axis_and_commands_move_the_jaws(emulator, channel):
    with make_gripper(channel) as g:
        assert emulator.axis_state == AxisState.CLOSED_LOOP_CONTROL
        assert g.read().width == pytest.approx(0.085)
        g.command(GripperCommand(0.02))
        assert wait_until(lambda: abs(g.read().width - 0.02) < 1e-4)
        assert emulator.input_pos == pytest.approx(g.map.position(0.02))
        assert g.health().state == "closed_loop" and g.dropped() == 0
        assert 50 < g.health().detail["rate_hz"] < 150
    assert emulator.axis_state == AxisState.CLOSED_LOOP_CONTROL  # close holds, it does not drop the part


def test_grasp_is_detected_from_current(emulator, channel):
    with make_gripper(channel, grasp_current=2.0) as g:
        emulator.set_object(g.map.position(0.05))
        g.command(GripperCommand(0.0, max_force=40.0))
        assert wait_until(lambda: g.read().grasped)
        assert wait_until(lambda: g.read().force > 39.0)
        s = g.read()
        assert s.grasped and s.width == pytest.approx(0.05, abs=1e-4)
        assert s.force == pytest.approx(40.0)  # current limited to max_force / force_per_amp
        assert emulator.current_limit == pytest.approx(5.0)


def test_grasp_is_detected_from_position_error_when_current_is_low(channel):
    with OdriveEmulator(channel=channel, node_id=3, contact_gain=0.05) as emu, make_gripper(channel) as g:
        emu.set_object(g.map.position(0.06))
        g.command(GripperCommand(0.03))
        assert wait_until(lambda: g.read().grasped)
        assert g.read().force < g.config.grasp_current * g.config.force_per_amp
        g.command(GripperCommand(0.085))
        assert wait_until(lambda: not g.read().grasped)


def test_missing_heartbeat_is_a_fault_that_refuses_commands(emulator, channel):
    with make_gripper(channel) as g:
        emulator.stop_heartbeat()
        assert wait_until(lambda: g.health().state.startswith("fault: no heartbeat"))
        with pytest.raises(DeviceError, match="no heartbeat"):
            g.command(GripperCommand(0.04))
        assert wait_until(lambda: g.health().errors["heartbeat_timeouts"] == 1)
        emulator.resume_heartbeat()
        assert wait_until(lambda: g.health().state == "closed_loop")
        g.command(GripperCommand(0.04))


def test_axis_error_refuses_commands_until_cleared(emulator, channel):
    with make_gripper(channel) as g:
        emulator.inject_error(int(OdriveError.DRV_FAULT))
        assert wait_until(lambda: "DRV_FAULT" in g.health().state)
        with pytest.raises(DeviceError, match="DRV_FAULT"):
            g.command(GripperCommand(0.04))
        g.clear_errors()
        assert wait_until(lambda: g.health().state == "closed_loop")
        g.command(GripperCommand(0.04))
        assert wait_until(lambda: abs(g.read().width - 0.04) < 1e-4)


def test_estop_disarms_the_axis(emulator, channel):
    with make_gripper(channel) as g:
        g.estop()
        assert wait_until(lambda: "ESTOP_REQUESTED" in g.health().state)
        assert emulator.axis_state == AxisState.IDLE
        g.stop()  # always safe


def test_bus_errors_are_counted_and_reported(emulator, channel):
    with make_gripper(channel) as g:
        for _ in range(3):
            emulator.send_error_frame()
        assert wait_until(lambda: g.health().errors["error_frames"] == 3)
        assert g.health().state == "bus error"
        g._bus.shutdown()  # the interface goes away under the driver (cable, driver unload)
        with pytest.raises(DeviceError, match="send"):
            g.command(GripperCommand(0.04))
        assert g.health().errors["bus_errors"] >= 1


def test_connect_without_a_node_fails_clearly(channel):
    g = make_gripper(channel, connect_timeout=0.1)
    with pytest.raises(DeviceError, match="no heartbeat"):
        g.connect()
    assert not g.connected


def test_connect_fails_when_the_axis_cannot_arm(emulator, channel):
    emulator.inject_error(int(OdriveError.BAD_CONFIG))
    emulator._handle = lambda msg: None  # a node that ignores clear-errors as well (config fault persists)
    g = make_gripper(channel, connect_timeout=0.3)
    with pytest.raises(DeviceError, match="closed loop"):
        g.connect()


def _fuzz_frames(rng: np.random.Generator, n: int, node: int) -> list[can.Message]:
    frames = []
    for i in range(n):
        kind = i % 6
        data = rng.bytes(int(rng.integers(0, 9)))
        if kind == 0:  # random standard id, random payload
            frames.append(can.Message(arbitration_id=int(rng.integers(0, 0x800)), data=data, is_extended_id=False))
        elif kind == 1:  # random extended id
            frames.append(can.Message(arbitration_id=int(rng.integers(0, 1 << 29)), data=data, is_extended_id=True))
        elif kind == 2:  # our node, truncated heartbeat / estimates
            cmd = (Cmd.HEARTBEAT, Cmd.GET_ENCODER_ESTIMATES, Cmd.GET_IQ)[int(rng.integers(0, 3))]
            frames.append(can.Message(arbitration_id=arbitration_id(node, cmd), data=data[:7], is_extended_id=False))
        elif kind == 3:  # remote requests
            frames.append(can.Message(arbitration_id=arbitration_id(node, int(rng.integers(0, 32))),
                                      is_remote_frame=True, dlc=8, is_extended_id=False))
        elif kind == 4:  # our node, NaN estimates
            frames.append(can.Message(arbitration_id=arbitration_id(node, Cmd.GET_ENCODER_ESTIMATES),
                                      data=np.array([np.nan, 1.0], "<f4").tobytes(), is_extended_id=False))
        else:  # error frames
            frames.append(can.Message(is_error_frame=True, arbitration_id=0x4, data=bytes(8)))
    return frames


def _outcomes(g: CanGripper) -> int:
    return g.health().errors["frames"] + g.dropped()


def test_fuzzing_10000_frames_is_counted_and_never_escapes(emulator, channel):
    rng = np.random.default_rng(11)
    frames = [f for f in _fuzz_frames(rng, 10_000, node=3)
              if not (f.arbitration_id >> 5 == 3 and not f.is_extended_id and not f.is_remote_frame
                      and f.arbitration_id & 0x1F in (Cmd.ESTOP, Cmd.SET_AXIS_STATE, Cmd.SET_LIMITS))]
    with make_gripper(channel) as g, can.Bus(interface="virtual", channel=channel) as attacker:
        emulator.mute()
        time.sleep(0.05)
        start = _outcomes(g)
        for f in frames:
            attacker.send(f)
        assert wait_until(lambda: _outcomes(g) - start >= len(frames), timeout=10.0)
        time.sleep(0.05)
        assert _outcomes(g) - start == len(frames)
        errors = g.health().errors
        assert errors["malformed"] > 1000 and errors["other_node"] > 1000 and errors["remote"] > 1000
        assert errors["error_frames"] > 1000
        assert g._thread.is_alive()
        emulator.mute(False)
        g.clear_errors()  # fuzz frames for node 3 may have been commands the emulated firmware obeyed
        assert wait_until(lambda: g.health().state == "closed_loop", timeout=3.0)
        attacker.send(can.Message(arbitration_id=arbitration_id(3, Cmd.SET_INPUT_POS),
                                  data=SetInputPos(g.map.position(0.03)).payload(), is_extended_id=False))
        assert wait_until(lambda: abs(g.read().width - 0.03) < 1e-3)
