"""KukaFriRobot against the FRI controller emulator over loopback UDP: session, faults, staleness, fuzzing."""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable

import numpy as np
import pytest

from dpaftg_ctrl.clock import WallClock
from dpaftg_ctrl.devices import DeviceContext
from dpaftg_ctrl.drivers.fri.config import KukaFriConfig
from dpaftg_ctrl.drivers.fri.emulator import FriControllerEmulator
from dpaftg_ctrl.drivers.fri.framing import pack_datagram
from dpaftg_ctrl.drivers.fri.messages import ConnectionQuality, SessionState, encode_monitoring
from dpaftg_ctrl.drivers.fri.robot import KukaFriRobot
from dpaftg_ctrl.types import Severity

PERIOD_MS = 5.0


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(cond: Callable[[], bool], timeout: float = 3.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def make_pair(version: str = "1", mode: str = "process", **emu_kw):
    port = free_udp_port()
    cfg = KukaFriConfig(name="arm", port=port, bind_host="127.0.0.1", controller_host="127.0.0.1",
                        fri_version=version, send_period_ms=PERIOD_MS, reply_loop=mode)
    robot = KukaFriRobot(cfg, DeviceContext(WallClock()))
    emu = FriControllerEmulator(("127.0.0.1", port), version=version, send_period_ms=PERIOD_MS, stage_cycles=4,
                                **emu_kw)
    return robot, emu


def drive(robot: KukaFriRobot, qd: np.ndarray, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        robot.command_velocity(qd)
        time.sleep(1 / 60)


def active(robot: KukaFriRobot) -> bool:
    return robot.health().state == "COMMANDING_ACTIVE"


@pytest.mark.parametrize("mode", ["process", "thread"])
@pytest.mark.parametrize("version", ["1", "2.7"])
def test_session_reaches_commanding_active_and_tracks(version, mode):
    robot, emu = make_pair(version, mode)
    with emu, robot:
        assert wait_for(lambda: active(robot))
        q0 = robot.read().q.copy()
        qd = np.zeros(7)
        qd[6] = 0.5
        drive(robot, qd, 0.5)
        q1 = robot.read().q
        assert q1[6] - q0[6] > 0.1  # moved the commanded joint
        assert np.allclose(q1[:6], q0[:6], atol=1e-9)
        health = robot.health()
        assert health.detail["tracking_performance"] is not None
        # FAIR is what the emulator rates a client that a loaded machine delays; POOR would end commanding
        assert health.detail["quality"] in ("FAIR", "GOOD", "EXCELLENT")
        assert health.detail["reply_loop"] == mode
        assert health.detail["replies_sent"] > 50 and health.detail["position_commands_sent"] > 50
        assert health.detail["received"] >= health.detail["replies_sent"]
        processing, turnaround = robot.reply_times()  # one entry per reply; the loop goes on replying meanwhile
        replies = robot.health().detail["replies_sent"]
        assert processing.size <= replies <= processing.size + 100 and np.all(processing > 0)
        assert turnaround.size == processing.size and np.all(turnaround >= 0)
    log = emu.log
    assert log.replies > 50 and log.position_commands > 50
    assert log.sequence_errors == 0 and log.decode_errors == 0 and log.wrong_id == 0
    assert log.commands_outside_active == 0 and log.velocity_violations == 0 and log.missing_commands == 0
    assert sum(robot.errors.snapshot().values()) == 0


@pytest.mark.parametrize("mode", ["process", "thread"])
def test_faults_never_command_outside_commanding_active(mode):
    robot, emu = make_pair("1", mode, seed=3)
    qd = np.zeros(7)
    qd[0] = 0.4
    with emu, robot:
        assert wait_for(lambda: active(robot))
        drive(robot, qd, 0.2)
        emu.packet_loss = emu.reply_loss = 0.1  # 10 % both ways: the session degrades, nothing unsafe
        drive(robot, qd, 0.6)
        emu.packet_loss = emu.reply_loss = 0.0
        emu.delay_spike(0.02, 0.1)
        drive(robot, qd, 0.3)
        # quality falling to POOR: the driver ramps to zero and says so; the controller leaves command mode
        assert wait_for(lambda: active(robot))
        drive(robot, qd, 0.1)
        robot.drain_events()
        emu.set_quality(ConnectionQuality.POOR)
        assert wait_for(lambda: robot.health().detail["quality"] == "POOR")
        drive(robot, qd, 0.3)
        events = robot.drain_events()
        assert any("quality POOR" in e.message for e in events)
        assert any(e.severity == Severity.STOP for e in events)
        assert robot.health().state != "COMMANDING_ACTIVE"
        assert np.allclose(robot.commanded_velocity, 0.0)
        emu.set_quality(None)
        assert wait_for(lambda: active(robot))
        # the session leaving COMMANDING_ACTIVE (Sunrise motion paused): a STOP event, commands end
        drive(robot, qd, 0.2)
        emu.set_session_state(SessionState.MONITORING_READY)
        assert wait_for(lambda: robot.health().state == "MONITORING_READY")
        sent = emu.log.position_commands
        drive(robot, qd, 0.2)
        assert emu.log.position_commands == sent
        assert any(e.severity == Severity.STOP and "left COMMANDING_ACTIVE" in e.message
                   for e in robot.drain_events())
        assert np.allclose(robot.commanded_velocity, 0.0)
    log = emu.log
    assert log.dropped_out > 0 and log.dropped_in > 0 and log.delayed_out > 0
    assert log.commands_outside_active == 0 and log.velocity_violations == 0
    assert log.sequence_errors == 0 and log.decode_errors == 0


@pytest.mark.parametrize("mode", ["process", "thread"])
def test_watchdog_stops_the_arm_when_commands_stop(mode):
    robot, emu = make_pair("2.5", mode)
    qd = np.zeros(7)
    qd[3] = 0.5
    with emu, robot:
        assert wait_for(lambda: active(robot))
        drive(robot, qd, 0.3)
        assert abs(robot.commanded_velocity[3]) > 0.4
        time.sleep(0.4)  # no command: older than two control periods -> ramp (0.5 rad/s at 5 rad/s^2: 0.1 s)
        assert np.allclose(robot.commanded_velocity, 0.0)
        q_a = robot.read().q.copy()
        time.sleep(0.1)
        assert np.allclose(robot.read().q, q_a, atol=1e-4)
        assert robot.health().detail["watchdog_expired"]


def test_a_stopped_stream_is_stale_within_one_period():
    robot, emu = make_pair("1")
    with robot:
        with emu:
            assert wait_for(lambda: robot.read() is not None)
            assert not robot.health().is_stale(4 * PERIOD_MS * 1e-3)
        time.sleep(2 * PERIOD_MS * 1e-3)
        assert robot.health().is_stale(PERIOD_MS * 1e-3)
        assert wait_for(lambda: robot.health().state == "connection_lost", timeout=1.0)
        assert robot.errors["connection_lost"] == 1


def test_fuzzed_datagrams_are_counted_and_never_raise():
    robot, emu = make_pair("1")
    rng = random.Random(7)
    template_emu = FriControllerEmulator(("127.0.0.1", 9))
    template_emu.state = SessionState.COMMANDING_ACTIVE
    good = encode_monitoring(template_emu._monitoring_message(0.0))
    template_emu.stop()
    frames = []
    for i in range(10_000):
        kind = i % 3
        if kind == 0:
            frames.append(rng.randbytes(rng.randint(0, 2000)))
        elif kind == 1:
            frames.append(good[:len(good) - rng.randint(1, 60)])  # cut inside the last field
        else:
            msg = _with_id(good, rng.choice([0, 1, 0x34001, 0x245141, 2**32 - 1]))
            frames.append(msg)
    with robot, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        port = robot.local_address[1]
        for start in range(0, len(frames), 100):
            for f in frames[start:start + 100]:
                tx.sendto(f, ("127.0.0.1", port))
            target = start + min(100, len(frames) - start)
            assert wait_for(lambda t=target: _dropped(robot) >= t, timeout=5.0)
        counts = robot.errors.snapshot()
        assert _dropped(robot) == 10_000, counts
        assert counts["internal_errors"] == 0 and counts["wrong_id"] > 3000 and counts["decode_errors"] > 3000
        assert robot.read() is None and robot.reply_loop_alive
        # the driver still serves a real controller afterwards
        with emu:
            assert wait_for(lambda: robot.read() is not None)


def _dropped(robot: KukaFriRobot) -> int:
    c = robot.errors.snapshot()
    return c["framing_errors"] + c["decode_errors"] + c["wrong_id"]


def _with_id(good: bytes, message_id: int) -> bytes:
    from dpaftg_ctrl.drivers.fri.messages import MessageHeader, decode_monitoring

    msg = decode_monitoring(good)
    msg = type(msg)(MessageHeader(message_id, msg.header.sequence_counter, 0), msg.robot_info, msg.monitor_data,
                    msg.connection_info, msg.ipo_data)
    return pack_datagram(encode_monitoring(msg), "1")


def test_a_dead_reply_process_is_a_fault_with_a_stop_event():
    robot, emu = make_pair("1")
    with emu, robot:
        assert wait_for(lambda: active(robot))
        robot.drain_events()
        pid = robot._channel.pid
        assert pid > 0 and pid != os.getpid()
        os.kill(pid, signal.SIGKILL)
        assert wait_for(lambda: not robot.reply_loop_alive)
        assert robot.health().state.startswith("fault")
        events = robot.drain_events()
        assert any(e.severity == Severity.STOP and "reply loop exited" in e.message for e in events)
        assert not robot.drain_events()  # reported once


def test_the_reply_process_ignores_sigint_and_keeps_answering():
    robot, emu = make_pair("1")
    with emu, robot:
        assert wait_for(lambda: active(robot))
        os.kill(robot._channel.pid, signal.SIGINT)  # Ctrl-C reaches the whole process group
        sent = robot.health().detail["replies_sent"]
        time.sleep(0.2)
        assert robot.reply_loop_alive and robot.health().detail["replies_sent"] > sent + 10


_ORPHAN_SCRIPT = """
import sys, time
from dpaftg_ctrl.clock import WallClock
from dpaftg_ctrl.drivers.fri.config import KukaFriConfig
from dpaftg_ctrl.drivers.fri.robot import KukaFriRobot
from dpaftg_ctrl.devices import DeviceContext
robot = KukaFriRobot(KukaFriConfig(name="arm", port=int(sys.argv[1]), bind_host="127.0.0.1",
                                   controller_host="127.0.0.1"),
                     DeviceContext(WallClock()))
robot.connect()
print(robot._channel.pid, flush=True)
time.sleep(60)
"""


def _exited(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")  # a zombie nobody reaped has exited
    except FileNotFoundError:
        return True


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_the_reply_process_exits_when_the_control_process_dies():
    parent = subprocess.Popen([sys.executable, "-c", _ORPHAN_SCRIPT, str(free_udp_port())],
                              stdout=subprocess.PIPE, text=True)
    try:
        child = int(parent.stdout.readline())
        assert not _exited(child)
        parent.kill()  # no close(), no atexit: only the pipe's EOF tells the reply process
        parent.wait()
        assert wait_for(lambda: _exited(child), timeout=3.0)
    finally:
        if parent.poll() is None:
            parent.kill()


def test_receive_multiplier_every_third_message_answered_none_missed():
    robot, emu = make_pair("1", receive_multiplier=3)
    qd = np.zeros(7)
    qd[6] = 0.3
    with emu, robot:
        assert wait_for(lambda: active(robot))
        drive(robot, qd, 0.5)
    s = emu.log.summary()
    assert s["missed"] == 0 and s["phase_resyncs"] == 0 and s["position_commands"] > 20
    assert s["not_due"] == pytest.approx(2 * (s["in_time"] + s["late"]), abs=3)  # two of every three
    assert s["velocity_violations"] == 0 and s["commands_outside_active"] == 0


def test_the_port_is_not_shared_with_another_socket():
    robot, _ = make_pair("1", mode="thread")
    port = robot.config.port
    with robot:
        other, _ = make_pair("1", mode="thread")
        other = KukaFriRobot(other.config.model_copy(update={"port": port}), DeviceContext(WallClock()))
        with pytest.raises(OSError, match="cannot bind"):
            other.connect()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # nor a plain socket asking to share it
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            with pytest.raises(OSError):
                s.bind(("127.0.0.1", port))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # held by another process: refused as well
        s.bind(("127.0.0.1", port))
        with pytest.raises(OSError, match="another FRI client"):
            robot.connect()


@pytest.mark.parametrize("mode", ["process", "thread"])
def test_datagrams_from_any_other_sender_are_dropped_and_counted(mode):
    robot, emu = make_pair("1", mode=mode)
    template = FriControllerEmulator(("127.0.0.1", 9))
    template.state = SessionState.COMMANDING_ACTIVE
    good = encode_monitoring(template._monitoring_message(0.0))
    template.stop()
    with robot, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        stranger.bind(("127.0.0.2", 0))  # loopback, but not the controller's address
        stranger.settimeout(0.05)
        for _ in range(50):
            stranger.sendto(good, robot.local_address)
        assert wait_for(lambda: robot.errors["foreign_sender"] == 50)
        assert robot.read() is None and robot.health().detail["received"] == 0
        with pytest.raises(TimeoutError):
            stranger.recv(2048)  # never answered
        with emu:  # the controller itself is served
            assert wait_for(lambda: active(robot), timeout=10.0)
        assert robot.errors["foreign_sender"] == 50


def test_a_robot_without_its_controller_host_is_refused():
    from dpaftg_ctrl.devices import DeviceError

    with pytest.raises(DeviceError, match="controller_host"):
        KukaFriRobot(KukaFriConfig(name="arm", port=free_udp_port(), bind_host="127.0.0.1"),
                     DeviceContext(WallClock()))
    robot = KukaFriRobot(KukaFriConfig(name="arm", port=free_udp_port(), bind_host="127.0.0.1",
                                       controller_host="no-such-host.invalid"), DeviceContext(WallClock()))
    with pytest.raises(DeviceError, match="cannot resolve"):
        robot.connect()
