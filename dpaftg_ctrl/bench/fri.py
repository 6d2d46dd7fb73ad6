"""``dpaftg bench fri``: the FRI client against the controller emulator over loopback UDP.

The emulator runs in its own process (as the controller is its own machine) and logs every monitoring message
and whether its reply arrived within the send period; this process runs ``KukaFriRobot`` with a 60 Hz loop
commanding a slow joint-velocity sine. Prints reply latency p50/p99 (emulator send -> reply received) and the
driver's own decode-to-send time, the missed replies, and the protocol checks; ``--json`` writes them.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fri", help="FRI client vs emulator over loopback: reply latency, missed replies")
    p.add_argument("--duration", type=float, default=10.0, help="seconds of session (acceptance: 60)")
    p.add_argument("--period-ms", type=float, default=5.0, help="FRI send period (1-5 ms)")
    p.add_argument("--version", choices=["1", "2.5", "2.7"], default="1")
    p.add_argument("--json", default=None, help="write the figures here")
    p.set_defaults(func=run)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ms(seconds: float | None) -> float | None:
    return None if seconds is None else 1e3 * seconds


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from dpaftg_ctrl.clock import WallClock
    from dpaftg_ctrl.registry import DeviceContext, default_registry

    cfg_cls = default_registry().config_class("robot", "kuka_fri")
    port = _free_udp_port()
    cfg = cfg_cls(name="bench_arm", port=port, bind_host="127.0.0.1", fri_version=args.version,
                  send_period_ms=args.period_ms)
    robot = default_registry().create(cfg, DeviceContext(WallClock()))
    with tempfile.TemporaryDirectory() as tmp:
        log_path = Path(tmp) / "emulator.json"
        settle = 1.0
        emu = subprocess.Popen(
            [sys.executable, "-m", "dpaftg_ctrl.drivers.fri.emulator", "--client-port", str(port),
             "--period-ms", str(args.period_ms), "--version", args.version,
             "--duration", str(args.duration + settle), "--json", str(log_path)],
            stdout=subprocess.DEVNULL)
        try:
            with robot:
                t0 = time.monotonic()
                next_t = t0
                qd = np.zeros(robot.dof)
                while time.monotonic() - t0 < args.duration + settle and emu.poll() is None:
                    t = time.monotonic() - t0
                    qd[:] = 0.0
                    qd[6] = 0.3 * math.sin(2 * math.pi * 0.2 * t)
                    robot.command_velocity(qd)
                    next_t += 1 / 60
                    time.sleep(max(0.0, next_t - time.monotonic()))
                health = robot.health()
                processing = np.array(robot.reply_processing_s)
            emu.wait(timeout=10)
        finally:
            if emu.poll() is None:
                emu.kill()
        log = json.loads(log_path.read_text())
    figures = {
        "fri_version": args.version, "period_ms": args.period_ms, "duration_s": args.duration,
        "monitoring_sent": log["sent"], "replies": log["replies"], "replies_due": log["due"],
        "in_time": log["in_time"], "missed_replies": log["missed"], "late_replies": log["late"],
        "artefacts": {k: log[k] for k in ("idle", "before_client", "not_due", "after_client", "unjudged_at_stop",
                                          "unsent_at_stop", "dropped_out")},
        "emulator_overruns": log["overruns"],
        "emulator_send_lateness_p99_ms": _ms(log["send_lateness_p99_s"]),
        "reply_latency_p50_ms": _ms(log["latency_p50_s"]), "reply_latency_p99_ms": _ms(log["latency_p99_s"]),
        "reply_latency_max_ms": _ms(log["latency_max_s"]),
        "controller_view_latency_p99_ms": _ms(log["controller_latency_p99_s"]),
        "driver_processing_p50_us": float(np.percentile(processing, 50) * 1e6) if processing.size else None,
        "driver_processing_p99_us": float(np.percentile(processing, 99) * 1e6) if processing.size else None,
        "position_commands": log["position_commands"], "sequence_errors": log["sequence_errors"],
        "commands_outside_active": log["commands_outside_active"],
        "velocity_violations": log["velocity_violations"], "final_state": log["state"],
        "driver_errors": dict(health.errors), "state_changes": len(log["state_changes"]),
        "missed_seqs": log["missed_seqs"][:10], "late_seqs": log["late_seqs"][:10],
    }
    for key, value in figures.items():
        print(f"{key:28s} {value:.3f}" if isinstance(value, float) else f"{key:28s} {value}")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1))
    return 0
