"""``dpaftg check-hw --cell CONFIG [--emulate]``: connect to every device of a cell and report its figures.

For each device: type, measured rate (Hz), latency p50/p99 (device-to-host where the device time-stamps in
the host's clock, else the age of the newest sample when read, which is what a controller sees), health
state, error counters and one sample. Exit code 0 when every device delivered fresh samples in a healthy
state, 1 on any fault, 2 when the config is refused. Nothing is commanded: robots, grippers only stream.

``--emulate`` first starts, on loopback, an emulator for every device and points the config at it: the FRI
controller emulator per arm (UDP), the RDT emulator per F/T sensor (UDP + its calibration page over HTTP),
an ODrive emulator per gripper on an in-process python-can virtual bus, and a synthetic librealsense
recording per camera, played back through pyrealsense2. Drivers and emulators are reached by import strings
(as the registry reaches drivers), never imported statically.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dpaftg_ctrl.config.devices import DEVICE_SECTIONS
from dpaftg_ctrl.refs import resolve

if TYPE_CHECKING:
    from dpaftg_ctrl.config.cell_config import CellConfig
    from dpaftg_ctrl.registry import Registry

__all__ = ["DeviceReport", "check_devices", "emulated_cell", "register"]

BAD_STATES = ("closed", "connection_lost", "waiting", "waiting_for_controller", "stale", "reconnecting", "IDLE",
              "bus error")
MAX_AGE_S = 0.5  # a sample older than this at the end of the check is a fault whatever the driver says
RECOVERY_S = 0.3  # a device that reads bad at the end gets this long to show it recovers
POLL_HZ = 500.0


@dataclass
class DeviceReport:
    name: str
    kind: str
    type: str
    ok: bool = False
    error: str | None = None
    rate_hz: float | None = None
    latency_p50_s: float | None = None
    latency_p99_s: float | None = None
    latency_kind: str = "age"  # "device": capture-to-receive, "age": sample age when read
    state: str = ""
    age_s: float | None = None
    samples: int = 0
    errors: dict[str, int] = field(default_factory=dict)
    sample: str = ""
    faults: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def describe_sample(sample: Any) -> str:
    from dpaftg_ctrl.types import Frame, GripperState, JointState, Wrench

    if isinstance(sample, Wrench):
        f, t = sample.force, sample.torque
        return f"F=[{f[0]:+.3f} {f[1]:+.3f} {f[2]:+.3f}] N  T=[{t[0]:+.4f} {t[1]:+.4f} {t[2]:+.4f}] N m"
    if isinstance(sample, JointState):
        return "q=[" + " ".join(f"{v:+.3f}" for v in sample.q) + "] rad"
    if isinstance(sample, Frame):
        depth = "" if sample.depth is None else f" + depth {sample.depth.shape[1]}x{sample.depth.shape[0]}"
        return (f"{sample.color.shape[1]}x{sample.color.shape[0]} RGB{depth}, frame {sample.frame_number}, "
                f"mean {float(sample.color.mean()):.1f}")
    if isinstance(sample, GripperState):
        return f"width {sample.width * 1000:.1f} mm, force {sample.force:.1f} N, grasped {sample.grasped}"
    return repr(sample)[:100]


class _Poller:
    """Reads every device at POLL_HZ on one thread: distinct samples and the age of the newest when read."""

    def __init__(self, devices: dict[str, Any], clock: Any) -> None:
        self.devices = devices
        self.clock = clock
        self.ages: dict[str, list[float]] = {n: [] for n in devices}
        self.distinct: dict[str, int] = dict.fromkeys(devices, 0)
        self.first_last: dict[str, list[float]] = {}
        self._last: dict[str, Any] = {}
        self._stop = threading.Event()

    def run(self, duration: float) -> None:
        end = time.monotonic() + duration
        period = 1.0 / POLL_HZ
        while time.monotonic() < end:
            now = self.clock.now()
            for name, dev in self.devices.items():
                try:
                    s = dev.read()
                except Exception:
                    continue
                if s is None:
                    continue
                self.ages[name].append(max(0.0, now - s.stamp))
                if s is not self._last.get(name):
                    self._last[name] = s
                    self.distinct[name] += 1
                    self.first_last.setdefault(name, [s.stamp, s.stamp])[1] = s.stamp
            time.sleep(period)


def _percentiles(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    import numpy as np

    arr = np.array(values)
    return float(np.percentile(arr, 50)), float(np.percentile(arr, 99))


def _health_faults(health: Any) -> list[str]:
    """What is wrong with a device's health at the end of the check (empty: nothing)."""
    faults = []
    if health.age_s is not None and health.age_s > MAX_AGE_S:
        faults.append(f"newest sample {health.age_s:.3f} s old")
    if health.state in BAD_STATES or health.state.startswith("fault"):
        faults.append(f"state {health.state}")
    return faults


def _settled_health(dev: Any, rep: DeviceReport) -> Any:
    """The device's health, looked at again for up to RECOVERY_S when it reads bad: a stream that was stale
    for one instant (a stall of the whole machine delays the device's emulator and its receiver alike)
    recovers at once and is noted, not failed; a dead one stays bad and is a fault."""
    health = dev.health()
    if not _health_faults(health):
        return health
    first, t0 = health.state, time.monotonic()
    while time.monotonic() - t0 < RECOVERY_S:
        time.sleep(0.01)
        health = dev.health()
        if not _health_faults(health):
            rep.notes.append(f"state {first!r} at the end of sampling, {health.state!r} "
                             f"{(time.monotonic() - t0) * 1e3:.0f} ms later")
            return health
    return health


def check_devices(cfg: CellConfig, duration: float = 2.0, registry: Registry | None = None) -> list[DeviceReport]:
    """Connect to every device of ``cfg``, sample for ``duration`` s, close; one report each."""
    from dpaftg_ctrl.cell import build_device
    from dpaftg_ctrl.clock import WallClock
    from dpaftg_ctrl.devices import DeviceContext

    clock = WallClock()
    context = DeviceContext(clock=clock, cfg=cfg)
    reports: dict[str, DeviceReport] = {}
    devices: dict[str, Any] = {}
    try:
        for dev_cfg in cfg.devices():
            rep = reports[dev_cfg.name] = DeviceReport(dev_cfg.name, dev_cfg.kind, dev_cfg.type)
            try:
                dev = build_device(dev_cfg, context, registry)
                dev.connect()
            except Exception as exc:
                rep.error = f"{type(exc).__name__}: {exc}"
                rep.faults.append("connect failed")
                continue
            devices[dev_cfg.name] = dev
        poller = _Poller(devices, clock)
        poller.run(duration)
        for name, dev in devices.items():
            rep = reports[name]
            health = _settled_health(dev, rep)
            rep.state, rep.age_s, rep.errors = health.state, health.age_s, dict(health.errors)
            rep.samples = poller.distinct[name]
            detail = dict(health.detail)
            rate = detail.get("rate_hz")
            if rate is None and name in poller.first_last and rep.samples > 1:
                first, last = poller.first_last[name]
                rate = (rep.samples - 1) / (last - first) if last > first else None
            rep.rate_hz = rate
            if detail.get("latency_p50_s") is not None:
                rep.latency_p50_s, rep.latency_p99_s = detail["latency_p50_s"], detail["latency_p99_s"]
                rep.latency_kind = "device"
            else:
                rep.latency_p50_s, rep.latency_p99_s = _percentiles(poller.ages[name])
            sample = dev.read()
            rep.sample = "" if sample is None else describe_sample(sample)
            if sample is None:
                rep.faults.append("no sample")
            rep.faults += _health_faults(health)
    finally:
        for dev in devices.values():
            with contextlib.suppress(Exception):
                dev.close()
    for rep in reports.values():
        rep.ok = not rep.faults
    return list(reports.values())


def emulated_cell(cfg: CellConfig, stack: contextlib.ExitStack, workdir: Path,
                  emulators: dict[str, str] | None = None, registry: Registry | None = None) -> CellConfig:
    """Start an emulator for every device of ``cfg`` (the driver table's, ``registry``); the returned config
    points every device at its own. ``emulators``: device type -> emulator reference, in place of the
    table's for those types (``dpaftg record``'s hand-guided arms)."""
    from dpaftg_ctrl.registry import default_registry

    registry = registry or default_registry()
    updates: dict[str, tuple[Any, ...]] = {}
    for section in DEVICE_SECTIONS:
        out = []
        for dev in getattr(cfg, section):
            ref = (emulators or {}).get(dev.type) or registry.emulator(dev.kind, dev.type)
            if ref is None:
                raise ValueError(f"no emulator for device type '{dev.type}' ({dev.name})")
            out.append(resolve(ref)(dev, stack, workdir))
        updates[section] = tuple(out)
    return cfg.model_copy(update=updates)


def _fmt_s(v: float | None) -> str:
    return "-" if v is None else f"{v * 1000:.2f} ms"


def print_report(reports: list[DeviceReport], out: Any = None) -> None:
    out = out or sys.stdout
    for r in reports:
        verdict = "OK   " if r.ok else "FAULT"
        rate = "-" if r.rate_hz is None else f"{r.rate_hz:.1f} Hz"
        print(f"{verdict} {r.kind:<12} {r.name:<14} type {r.type:<11} rate {rate:<10} "
              f"latency({r.latency_kind}) p50 {_fmt_s(r.latency_p50_s)} p99 {_fmt_s(r.latency_p99_s)}  "
              f"state {r.state or '-'}", file=out)
        nonzero = {k: v for k, v in r.errors.items() if v}
        if nonzero:
            print(f"      counters {nonzero}", file=out)
        if r.sample:
            print(f"      sample   {r.sample}", file=out)
        if r.error:
            print(f"      error    {r.error}", file=out)
        if r.notes:
            print(f"      note     {'; '.join(r.notes)}", file=out)
        if r.faults:
            print(f"      faults   {'; '.join(r.faults)}", file=out)
    bad = [r.name for r in reports if not r.ok]
    print(f"{len(reports) - len(bad)}/{len(reports)} devices OK" + (f"; faults: {', '.join(bad)}" if bad else ""),
          file=out)


def _run(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.config.cell import load_cell_config
    from dpaftg_ctrl.config.errors import ConfigError

    try:
        cfg = load_cell_config(args.cell, overrides=args.overrides)
    except (ConfigError, OSError) as exc:
        print(f"check-hw: {exc}", file=sys.stderr)
        return 2
    if args.only:
        wanted = set(args.only)
        unknown = wanted - {d.name for d in cfg.devices()}
        if unknown:
            print(f"check-hw: no device named {sorted(unknown)} in {args.cell}", file=sys.stderr)
            return 2
        cfg = cfg.model_copy(update={s: tuple(d for d in getattr(cfg, s) if d.name in wanted)
                                       for s in DEVICE_SECTIONS})
    with contextlib.ExitStack() as stack:
        if args.emulate:
            workdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="dpaftg-check-hw-")))
            try:
                cfg = emulated_cell(cfg, stack, workdir)
            except Exception as exc:
                print(f"check-hw: cannot start the emulators: {type(exc).__name__}: {exc}", file=sys.stderr)
                return 1
            print(f"emulators started on loopback for {len(cfg.devices())} devices", flush=True)
        reports = check_devices(cfg, args.duration)
    print_report(reports)
    if args.json:
        Path(args.json).write_text(json.dumps([r.to_dict() for r in reports], indent=1))
    return 0 if all(r.ok for r in reports) else 1


def register(sub: argparse._SubParsersAction) -> None:
    from dpaftg_ctrl.config.overrides import add_set_argument

    p = sub.add_parser("check-hw", help="connect to every device of a cell and report rate, latency, health")
    p.add_argument("--cell", required=True, help="cell config (YAML)")
    p.add_argument("--emulate", action="store_true", help="start every device's emulator on loopback first")
    p.add_argument("--duration", type=float, default=2.0, help="seconds of sampling per run (default 2)")
    p.add_argument("--only", nargs="+", metavar="NAME", help="check only these devices")
    p.add_argument("--json", default=None, help="also write the reports here")
    add_set_argument(p)
    p.set_defaults(func=_run)
