"""``dpaftg bench fri``: the FRI client against the controller emulator over loopback UDP.

The emulator runs in its own process (as the controller is its own machine) and logs every monitoring message:
whether a reply was due, whether it came, how late (kernel receive stamps; see ``EmulatorLog``). This process
runs ``KukaFriRobot`` with a 60 Hz loop commanding a slow joint-velocity sine, optionally holding the GIL for
``--control-load-ms`` of pure-Python work per tick (what a policy or the safety filter does to a reply thread).
The client stays connected until the emulator has stopped, so that no shutdown artefact counts as a miss;
the driver's "connection lost" that the emulator's stop itself causes is reported apart.

Prints missed and late replies, the artefacts counted apart, reply latency p50/p99/max (emulator send ->
reply received), the driver's decode-to-send and kernel-receive-to-send times, and the protocol checks;
``--json`` writes them, ``--records`` the emulator's per-message records (.npz).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fri", help="FRI client vs emulator over loopback: reply latency, missed replies")
    p.add_argument("--duration", type=float, default=10.0, help="seconds of session (acceptance: 60)")
    p.add_argument("--period-ms", type=float, default=5.0, help="FRI send period (1-5 ms)")
    p.add_argument("--version", choices=["1", "2.5", "2.7"], default="1")
    p.add_argument("--reply-loop", choices=["process", "thread"], default="process",
                   help="where the driver's reply loop runs (config field reply_loop)")
    p.add_argument("--reply-priority", type=int, default=None,
                   help="SCHED_FIFO priority of the reply process (default: the config's; 0: none)")
    p.add_argument("--emulator-priority", type=int, default=0,
                   help="SCHED_FIFO priority of the emulator process (it stands for a real-time controller)")
    p.add_argument("--control-load-ms", type=float, default=0.0,
                   help="pure-Python work (holding the GIL) per 60 Hz tick of the control loop")
    p.add_argument("--json", default=None, help="write the figures here")
    p.add_argument("--records", default=None, help="write the emulator's per-message records here (.npz)")
    p.set_defaults(func=run)


def _ms(seconds: float | None) -> float | None:
    return None if seconds is None else 1e3 * seconds


def _busy(seconds: float) -> None:
    end = time.perf_counter() + seconds
    x = 0
    while time.perf_counter() < end:
        for i in range(200):
            x += i * i


def _pct(values: Any, q: float, scale: float = 1e6) -> float | None:
    import numpy as np

    return float(np.percentile(values, q) * scale) if len(values) else None


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from dpaftg_ctrl.cell import build_device
    from dpaftg_ctrl.clock import WallClock
    from dpaftg_ctrl.devices import DeviceContext
    from dpaftg_ctrl.net import free_udp_port
    from dpaftg_ctrl.registry import default_registry

    if args.duration <= 0 or not 0.1 <= args.period_ms <= 100:
        print("bench fri: --duration must be > 0 and --period-ms within 0.1-100", file=sys.stderr)
        return 2
    cfg_cls = default_registry().config_class("robot", "kuka_fri")
    port = free_udp_port()
    extra = {} if args.reply_priority is None else {"reply_priority": args.reply_priority}
    cfg = cfg_cls(name="bench_arm", port=port, bind_host="127.0.0.1", controller_host="127.0.0.1",
                  fri_version=args.version, send_period_ms=args.period_ms, reply_loop=args.reply_loop, **extra)
    robot = build_device(cfg, DeviceContext(WallClock()))
    load_s = args.control_load_ms * 1e-3
    load_avg = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        log_path, rec_path = Path(tmp) / "emulator.json", Path(tmp) / "records.npz"
        settle = 1.0
        with robot:  # up before the emulator sends: its first datagrams find the client listening
            emu = subprocess.Popen(
                [sys.executable, "-m", "dpaftg_ctrl.drivers.fri.emulator_cli", "--client-port", str(port),
                 "--period-ms", str(args.period_ms), "--version", args.version,
                 "--duration", str(args.duration + settle), "--json", str(log_path),
                 "--realtime-priority", str(args.emulator_priority)]
                + (["--records", str(rec_path)] if args.records else []),
                stdout=subprocess.DEVNULL)
            try:
                t0 = next_t = time.monotonic()
                qd = np.zeros(robot.dof)
                hard_end = t0 + args.duration + settle + 30.0
                while emu.poll() is None and time.monotonic() < hard_end:  # until the emulator has stopped
                    t = time.monotonic() - t0
                    qd[:] = 0.0
                    qd[6] = 0.3 * math.sin(2 * math.pi * 0.2 * t)
                    robot.command_velocity(qd)
                    if load_s:
                        _busy(load_s)
                    next_t += 1 / 60
                    time.sleep(max(0.0, next_t - time.monotonic()))
                health = robot.health()
                processing, turnaround = robot.reply_times()
                # wall time of each connection-lost event: the one the emulator's stop causes is no failure
                wall_minus_cell = time.time() - robot.clock.now()
                lost_at = [e.stamp + wall_minus_cell for e in robot.drain_events() if "connection lost" in e.message]
            finally:
                if emu.poll() is None:
                    emu.kill()
                emu.wait(timeout=10)
        if emu.returncode != 0 or not log_path.exists():
            print(f"bench fri: the emulator failed (exit code {emu.returncode})", file=sys.stderr)
            return 1
        log = json.loads(log_path.read_text())
        if args.records:
            shutil.copyfile(rec_path, args.records)
    t_stop = log.get("t_stop")
    lost_after_stop = sum(1 for t in lost_at if t_stop is not None and t >= t_stop)
    errors = {k: v for k, v in health.errors.items() if v}
    if lost_after_stop:
        errors["connection_lost"] -= lost_after_stop
        errors = {k: v for k, v in errors.items() if v}
    figures = {
        "fri_version": args.version, "period_ms": args.period_ms, "duration_s": args.duration,
        "reply_loop": args.reply_loop, "scheduling": health.detail.get("scheduling"),
        "control_load_ms": args.control_load_ms, "emulator_priority": args.emulator_priority,
        "load_average_1_5_15": [round(v, 2) for v in load_avg],
        "monitoring_sent": log["sent"], "replies": log["replies"], "replies_due": log["due"],
        "in_time": log["in_time"], "missed_replies": log["missed"], "late_replies": log["late"],
        "artefacts": {k: log[k] for k in ("idle", "before_client", "not_due", "after_client", "unjudged_at_stop",
                                          "unsent_at_stop", "dropped_out")},
        "reply_latency_p50_ms": _ms(log["latency_p50_s"]), "reply_latency_p99_ms": _ms(log["latency_p99_s"]),
        "reply_latency_max_ms": _ms(log["latency_max_s"]),
        "controller_view_latency_p99_ms": _ms(log["controller_latency_p99_s"]),
        "emulator_overruns": log["overruns"],
        "emulator_send_lateness_p99_ms": _ms(log["send_lateness_p99_s"]),
        "driver_decode_to_send_p50_us": _pct(processing, 50), "driver_decode_to_send_p99_us": _pct(processing, 99),
        "driver_rx_to_send_p50_us": _pct(turnaround, 50), "driver_rx_to_send_p99_us": _pct(turnaround, 99),
        "driver_rx_to_send_max_us": float(turnaround.max() * 1e6) if turnaround.size else None,
        "driver_late_replies": health.detail.get("late_replies"),
        "position_commands": log["position_commands"], "sequence_errors": log["sequence_errors"],
        "commands_outside_active": log["commands_outside_active"],
        "velocity_violations": log["velocity_violations"], "final_state": log["state"],
        "driver_errors": errors,
        "connection_lost_after_emulator_stop": lost_after_stop,
        "state_changes": len(log["state_changes"]),
        "missed_seqs": log["missed_seqs"][:10], "late_seqs": log["late_seqs"][:10],
    }
    for key, value in figures.items():
        print(f"{key:32s} {value:.3f}" if isinstance(value, float) else f"{key:32s} {value}")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1))
    return 0
