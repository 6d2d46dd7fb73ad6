"""wrench/<sensor> keeps the sensor's native rate: every sample drain() returns, not one per control tick."""

from __future__ import annotations

import numpy as np

from dpaftg_ctrl.clock import SimClock
from dpaftg_ctrl.devices import ForceSensor
from dpaftg_ctrl.runtime.recorder import TickRecorder
from dpaftg_ctrl.types import FastObservation, JointState, Wrench


class QueueSensor(ForceSensor):
    """A sensor that produced several samples between two control ticks."""

    def __init__(self) -> None:
        super().__init__("ft", SimClock())
        self.queue: list[Wrench] = []

    def _open(self) -> None: ...

    def _close(self) -> None: ...

    def _read(self):
        return self.queue[-1] if self.queue else None

    def _drain(self):
        out, self.queue = self.queue, []
        return out

    def _tare(self) -> None: ...


class Writer:
    def __init__(self) -> None:
        self.rows: dict[str, list[tuple[float, dict]]] = {}

    def append(self, stream, t, **fields):
        self.rows.setdefault(stream, []).append((t, fields))


def test_every_drained_sample_is_recorded_once():
    sensor = QueueSensor()
    sensor.connect()
    sensor.start_capture()
    writer = Writer()
    rec = TickRecorder(writer, ["arm"], ["ft"], [], {}, sensors={"ft": sensor})
    joints = {"arm": JointState(0.0, np.zeros(7), np.zeros(7))}
    for tick in range(3):
        sensor.queue = [Wrench.from_vector(tick / 60 + i / 1000, np.full(6, i)) for i in range(16)]
        obs = FastObservation(tick / 60, joints, {"ft": sensor.queue[-1]})
        rec.control(tick / 60, obs, nominal={"arm": np.zeros(7)}, command={"arm": np.zeros(7)}, gripper_cmd={},
                    phase=-1, skill=-1)
    stamps = [t for t, _ in writer.rows["wrench/ft"]]
    assert len(stamps) == 48 and stamps == sorted(stamps)
    assert len(writer.rows["control"]) == 3


def test_default_drain_returns_every_captured_sample_once():
    sensor = QueueSensor()
    sensor.connect()
    sensor._drain = ForceSensor._drain.__get__(sensor)  # the interface's default: the capture queue
    sensor.samples.put(Wrench.from_vector(0.0, np.zeros(6)))  # before the capture: not kept
    assert sensor.drain() == [] and sensor.capturing  # the first drain starts the capture
    for k in range(3):
        sensor.samples.put(Wrench.from_vector(0.1 * (k + 1), np.zeros(6)))  # what a receive thread does
    assert [w.stamp for w in sensor.drain()] == [0.1, 0.2, 0.30000000000000004]
    assert sensor.drain() == []
