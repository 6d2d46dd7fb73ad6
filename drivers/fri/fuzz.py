"""Fuzz target ``fri``: FRI datagrams through the client's whole receive path (documented refusal: ``DecodeError``).

A case is a short session, all FRI versions: valid monitoring datagrams that bring a fresh session to
COMMANDING_ACTIVE, then one to four broken ones (truncated, bit-flipped, spliced, 2.7 frames with a wrong
length or CRC, fields replaced by extreme or non-finite numbers; or messages built with absurd contents:
joint positions of 1e300, a send period of 4e6 s, a receive multiplier of 2**32-1, a NaN tracking
performance). Each datagram runs what the reply loop runs (``unpack_datagram`` -> ``decode_monitoring`` ->
``FriSession.handle`` -> the reply's ``CommandEncoder``), without sockets. ``FramingError`` and
``WrongMessageId`` are ``DecodeError``s; a refused datagram is dropped and the session goes on with the next, as
in the reply loop (the case counts as refused). Checks on what is accepted: the reply decodes again
(``decode_command``) with the counters it was given, its joint positions are finite and within the
integrator's limits, and in COMMANDING_ACTIVE no reply moves a joint further than its velocity limit allows
in the longest reply period the client accepts. Command datagrams (the controller's side) are fuzzed too.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dpaftg_ctrl.config.datasheet import DATASHEETS
from dpaftg_ctrl.drivers.fri.fastpath import CommandEncoder
from dpaftg_ctrl.drivers.fri.framing import pack_datagram, unpack_datagram
from dpaftg_ctrl.drivers.fri.messages import (
    COMMAND_MESSAGE_ID,
    MONITORING_MESSAGE_ID,
    ClientCommandMode,
    CommandData,
    CommandMessage,
    ConnectionInfo,
    ConnectionQuality,
    ControlMode,
    DecodeError,
    DriveState,
    IpoData,
    MessageHeader,
    MonitorData,
    MonitoringMessage,
    OperationMode,
    OverlayType,
    RobotInfo,
    SafetyState,
    SessionState,
    decode_command,
    decode_monitoring,
    encode_command,
    encode_monitoring,
    traits,
)
from dpaftg_ctrl.drivers.fri.session import MAX_REPLY_PERIOD_S, CommandIntegrator, FriSession, IntegratorLimits
from dpaftg_ctrl.fuzzing.mutate import Mutator
from dpaftg_ctrl.fuzzing.target import Case, FuzzCheckError, FuzzTarget

__all__ = ["FriTarget"]

DOF = 7
PERIOD_MS = 5
VERSIONS = ("1", "2.5", "2.7")
_SHEET = DATASHEETS["iiwa7"]
LIMITS = IntegratorLimits(q_min=-np.array(_SHEET.q_max) + 0.01, q_max=np.array(_SHEET.q_max) - 0.01,
                          qd_max=np.array(_SHEET.qd_max), qdd_max=10.0, stop_deceleration=5.0)


def monitoring(seq: int, state: SessionState, q: np.ndarray, *, version: str,
               quality: ConnectionQuality = ConnectionQuality.EXCELLENT, period_ms: int = PERIOD_MS,
               multiplier: int = 1, tracking: float | None = 1.0, t: float = 1000.0,
               torque: np.ndarray | None = None) -> MonitoringMessage:
    """A monitoring message as a controller sends it in ``state``."""
    commanding = state in (SessionState.COMMANDING_WAIT, SessionState.COMMANDING_ACTIVE)
    tau = np.zeros(DOF) if torque is None else torque
    sec = math.floor(t)
    return MonitoringMessage(
        header=MessageHeader(MONITORING_MESSAGE_ID, seq & 0xFFFFFFFF, 0),
        robot_info=RobotInfo(DOF, SafetyState.NORMAL_OPERATION, (DriveState.ACTIVE,) * DOF,
                             OperationMode.AUTOMATIC_MODE, ControlMode.JOINT_IMPEDANCE_CONTROLMODE),
        monitor_data=MonitorData(
            measured_joint_position=tuple(q), measured_torque=tuple(tau),
            commanded_joint_position=tuple(q) if traits(version).commanded_joint_position else None,
            commanded_torque=tuple(tau), external_torque=(0.0,) * DOF,
            timestamp=(sec & 0xFFFFFFFF, min(999_999_999, int((t - sec) * 1e9)))),
        connection_info=ConnectionInfo(state, quality, period_ms, multiplier),
        ipo_data=IpoData(tuple(q), ClientCommandMode.JOINT_POSITION if commanding else None,
                         OverlayType.JOINT if commanding else None, tracking if commanding else None))


def _datagram(msg: MonitoringMessage, version: str) -> bytes:
    return pack_datagram(encode_monitoring(msg, version, DOF), version)


def _absurd(mut: Mutator, seq: int, q: np.ndarray, version: str) -> bytes:
    """A well-formed datagram whose contents no controller sends."""
    q = q.copy()
    kw: dict[str, Any] = {}
    k = mut.integer(0, 6)
    if k == 0:
        q[mut.integer(0, DOF - 1)] = mut.choice((1e300, -1e300, 7.0, -7.0, 3.5, mut.extreme_float()))
    elif k == 1:
        kw["period_ms"] = mut.choice((0, 101, 1000, 4_000_000_000, (1 << 32) - 1))
    elif k == 2:
        kw["multiplier"] = mut.choice((0, 2, 21, 101, (1 << 32) - 1))
    elif k == 3:
        kw["tracking"] = mut.choice((math.nan, math.inf, -math.inf, -1.0, 2.0, 1e300))
    elif k == 4:
        kw["t"] = mut.choice((0.0, 4294967295.999, 1e12))
    elif k == 5:
        kw["torque"] = np.full(DOF, mut.extreme_float())
    else:
        kw["quality"] = mut.choice(list(ConnectionQuality))
    state = mut.choice((SessionState.COMMANDING_ACTIVE, SessionState.COMMANDING_WAIT, SessionState.MONITORING_READY))
    try:
        return _datagram(monitoring(seq, state, q, version=version, **kw), version)
    except ValueError:  # the encoder refused it (an int beyond 64 bits): send the plain message
        return _datagram(monitoring(seq, state, q, version=version), version)


_TEMPLATES_PER_VERSION = 8


class FriTarget(FuzzTarget):
    name = "fri"
    documented = (DecodeError,)
    description = "FRI monitoring datagrams -> session -> reply (drivers/fri), and command datagrams"

    def setup(self) -> None:
        """Valid sessions, encoded once (the pure-Python encoder would otherwise cost more than the case)."""
        self.sessions: dict[str, list[tuple[np.ndarray, int, list[bytes]]]] = {}
        rng = np.random.default_rng(12)
        for version in VERSIONS:
            out = []
            for i in range(_TEMPLATES_PER_VERSION):
                q0 = rng.normal(0.0, 0.5, DOF)
                seq = (0, 100, 1 << 20, (1 << 32) - 4)[i % 4]
                states = [SessionState.MONITORING_READY, SessionState.COMMANDING_WAIT] + \
                    [SessionState.COMMANDING_ACTIVE] * 4
                out.append((q0, seq, [_datagram(monitoring(seq + k, st, q0, version=version), version)
                                      for k, st in enumerate(states)]))
            self.sessions[version] = out

    def generate(self, mut: Mutator) -> Case:
        version = mut.choice(VERSIONS)
        if mut.chance(0.12):  # the other direction: a command datagram, as the controller decodes it
            q = tuple(mut.normal(DOF))
            raw = pack_datagram(encode_command(CommandMessage(MessageHeader(COMMAND_MESSAGE_ID, 3, 4),
                                                              CommandData(joint_position=q)), version, DOF),
                                version)
            kind, data = mut.mutate(raw, max_random=300)
            return Case(kind, ("command", version, [data]))
        q0, seq, valid = mut.choice(self.sessions[version])
        prefix = valid[:2 + mut.integer(0, 3)] if mut.chance(0.7) else valid[:mut.integer(0, 4)]
        seq += len(prefix)
        broken, kinds = [], []
        for _ in range(mut.integer(1, 4)):
            if mut.chance(0.25):
                broken.append(_absurd(mut, seq, q0, version))
                kinds.append("structured")
            else:
                kind, data = mut.mutate(valid[-1], mut.choice(valid), max_random=1600)
                broken.append(data)
                kinds.append(kind)
            seq += 1
        return Case(kinds[0], ("monitoring", version, prefix + broken))

    def run(self, case: Case) -> None:
        direction, version, datagrams = case.data
        if direction == "command":
            self._command(datagrams[0], version)
            return
        integrator = CommandIntegrator(LIMITS, watchdog_timeout_s=0.05)
        session = FriSession(integrator, DOF, PERIOD_MS * 1e-3, "fuzz")
        encoder = CommandEncoder(version, DOF)
        now = 0.0
        last_active: np.ndarray | None = None
        refused: DecodeError | None = None
        for i, datagram in enumerate(datagrams):
            now += PERIOD_MS * 1e-3
            integrator.set_velocity(LIMITS.qd_max * (1.0 if i % 2 else -1.0), now)  # the fastest command there is
            before = session.state
            try:
                msg = decode_monitoring(unpack_datagram(datagram, version), version, DOF)
                reply = session.handle(msg, now)
            except DecodeError as exc:  # counted and dropped, as the reply loop does; the session goes on
                refused = refused or exc
                continue
            if reply is None:
                continue
            cd = reply.command_data
            q = None if cd is None else cd.joint_position
            out = decode_command(unpack_datagram(encoder.encode(reply.header.sequence_counter,
                                                               reply.header.reflected_sequence_counter, q),
                                                 version), version, DOF)
            if out.header.reflected_sequence_counter != msg.header.sequence_counter:
                raise FuzzCheckError("the reply does not reflect the monitoring message's counter")
            if q is None:
                continue
            qa = np.asarray(out.command_data.joint_position)  # type: ignore[union-attr]
            if not np.all(np.isfinite(qa)):
                raise FuzzCheckError(f"a reply commands non-finite joint positions {qa}")
            if session.state == SessionState.COMMANDING_ACTIVE:
                if np.any(qa < LIMITS.q_min - 1e-12) or np.any(qa > LIMITS.q_max + 1e-12):
                    raise FuzzCheckError(f"a reply commands {qa}, beyond the limits")
                if last_active is not None and before == SessionState.COMMANDING_ACTIVE:
                    step = np.abs(qa - last_active)
                    allowed = LIMITS.qd_max * MAX_REPLY_PERIOD_S + 1e-9
                    if np.any(step > allowed):
                        raise FuzzCheckError(f"one reply moves joints by {step.max():.3g} rad (at most "
                                             f"{allowed.max():.3g} in {MAX_REPLY_PERIOD_S} s)")
                last_active = qa
            else:
                last_active = None
        if refused is not None:
            raise refused

    def _command(self, datagram: bytes, version: str) -> None:
        msg = decode_command(unpack_datagram(datagram, version), version, DOF)
        cd = msg.command_data
        if cd is None:
            return
        for name in ("joint_position", "wrench", "joint_torque", "cartesian_pose"):
            values = getattr(cd, name)
            if values is not None and not all(math.isfinite(v) for v in values):
                raise FuzzCheckError(f"command {name} accepted non-finite values {values}")
