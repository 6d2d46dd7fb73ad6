"""Fuzz target ``can``: CANSimple frames (documented refusal: ``CanDecodeError``).

Cases: frames of every message the codec knows (heartbeats, encoder estimates, Iq, errors, and the commands
another master could put on the bus) with random and extreme contents (NaN and infinite float32, the
largest integers), broken by the usual mutations (wrong lengths, bits flipped), under random, extended and
other nodes' ids, as remote requests and error frames. Each frame runs ``cansimple.decode`` and then the
driver's receive path, ``CanGripper.handle_frame`` (no bus): what decodes must hold finite numbers and
decode the same after being encoded again; the driver must never raise, every frame lands in exactly one
counter, and what it publishes is finite.
"""

from __future__ import annotations

import math
import struct

import can

from dpaftg_ctrl.clock import SimClock
from dpaftg_ctrl.devices import DeviceContext
from dpaftg_ctrl.drivers.can_gripper.cansimple import (
    MESSAGES,
    CanDecodeError,
    ClearErrors,
    EncoderEstimates,
    Estop,
    GetError,
    Heartbeat,
    Iq,
    SetAxisState,
    SetControllerMode,
    SetInputPos,
    SetLimits,
    arbitration_id,
    decode,
)
from dpaftg_ctrl.drivers.can_gripper.config import CanGripperConfig
from dpaftg_ctrl.drivers.can_gripper.gripper import COUNTERS, CanGripper
from dpaftg_ctrl.fuzzing.mutate import Mutator
from dpaftg_ctrl.fuzzing.target import Case, FuzzCheckError, FuzzTarget

__all__ = ["CanTarget"]

NODE = 3


def _float(mut: Mutator) -> float:
    return mut.extreme_float() if mut.chance(0.3) else (mut.rng.random() - 0.5) * 40.0


def valid_message(mut: Mutator):
    k = mut.integer(0, 9)
    u32 = mut.choice((0, 1, 8, (1 << 32) - 1))
    if k == 0:
        return Heartbeat(u32, mut.integer(0, 255), mut.integer(0, 255), mut.chance(0.5))
    if k == 1:
        return EncoderEstimates(_float(mut), _float(mut))
    if k == 2:
        return Iq(_float(mut), _float(mut))
    if k == 3:
        return GetError(u32, mut.integer(0, (1 << 32) - 1))
    if k == 4:
        return SetAxisState(mut.integer(0, 13))
    if k == 5:
        return SetControllerMode(mut.integer(0, 3), mut.integer(0, 8))
    if k == 6:
        return SetInputPos(_float(mut), mut.choice((0.0, 1.0, 40.0)), mut.choice((0.0, -2.5, 40.0)))
    if k == 7:
        return SetLimits(_float(mut), _float(mut))
    if k == 8:
        return ClearErrors(mut.chance(0.5))
    return Estop()


def _payload(msg) -> bytes:
    try:
        return msg.payload()
    except (struct.error, OverflowError, ValueError):  # a float32 field cannot hold it: the bytes of inf
        return b"\x00\x00\x80\x7f" * (msg.fmt.size // 4) + bytes(msg.fmt.size % 4)


class CanTarget(FuzzTarget):
    name = "can"
    documented = (CanDecodeError,)
    description = "CANSimple frames (drivers/can_gripper/cansimple.py) through CanGripper.handle_frame"

    def setup(self) -> None:
        self.config = CanGripperConfig(name="gripper", robot="arm", interface="virtual", channel="fuzz",
                                       node_id=NODE)

    def generate(self, mut: Mutator) -> Case:
        frames = []
        kinds = []
        for _ in range(mut.integer(1, 4)):
            msg = valid_message(mut)
            node = NODE if mut.chance(0.8) else mut.integer(0, 63)
            data = _payload(msg)
            ident = arbitration_id(node, msg.cmd)
            extended = remote = error = False
            kind = "valid"
            r = mut.rng.random()
            if r < 0.55:
                kind, data = mut.mutate(data, max_random=8)
                data = data[:8]  # a CAN frame holds at most 8 bytes
            elif r < 0.65:
                kind, ident = "random", mut.integer(0, 0x7FF)
            elif r < 0.72:
                kind, ident, extended = "random", mut.integer(0, (1 << 29) - 1), True
            elif r < 0.8:
                kind, remote = "structured", True
            elif r < 0.85:
                kind, error = "structured", True
            kinds.append(kind)
            frames.append((ident, bytes(data), extended, remote, error))
        return Case(next((k for k in kinds if k != "valid"), "valid"), frames)

    def run(self, case: Case) -> None:
        gripper = CanGripper(self.config, DeviceContext(SimClock()))
        refused: CanDecodeError | None = None
        for k, (ident, data, extended, remote, error) in enumerate(case.data):
            try:
                _, msg = decode(ident, data, is_remote=remote, is_extended=extended)
            except CanDecodeError as exc:
                refused = refused or exc
            else:
                if not error:
                    self._check_decoded(ident, msg)
            frame = can.Message(arbitration_id=ident, data=data, is_extended_id=extended, is_remote_frame=remote,
                                is_error_frame=error, dlc=len(data) if not remote else 8)
            before = sum(gripper.errors.snapshot().get(c, 0) for c in COUNTERS)
            gripper.handle_frame(frame, float(k) * 1e-3)
            after = sum(gripper.errors.snapshot().get(c, 0) for c in COUNTERS)
            if after != before + 1:
                raise FuzzCheckError(f"a frame landed in {after - before} counters, expected exactly one")
            state = gripper._latest.get()  # (read() needs a connected bus)
            if state is not None and not all(math.isfinite(v) for v in (state.width, state.velocity, state.force)):
                raise FuzzCheckError(f"the driver published a non-finite state {state}")
        if refused is not None:
            raise refused

    @staticmethod
    def _check_decoded(ident: int, msg) -> None:
        for name in getattr(msg, "__slots__", ()):
            value = getattr(msg, name)
            if isinstance(value, float) and not math.isfinite(value):
                raise FuzzCheckError(f"{type(msg).__name__}.{name} decoded to {value}")
        again = decode(ident, msg.payload())[1]
        if again != msg:
            raise FuzzCheckError(f"{msg} decodes to {again} once encoded again")
        if type(msg) not in MESSAGES.values():
            raise FuzzCheckError(f"decoded to an unknown type {type(msg).__name__}")
