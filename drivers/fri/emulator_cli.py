"""The FRI controller emulator alone, for one arm: ``python -m dpaftg_ctrl.drivers.fri.emulator_cli``."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from dpaftg_ctrl.drivers.fri.emulator import FriControllerEmulator
from dpaftg_ctrl.scheduling import set_fifo

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dpaftg_ctrl.drivers.fri.emulator_cli",
                                description="Emulate a KUKA Sunrise controller's FRI side for one arm.")
    p.add_argument("--client-host", default="127.0.0.1", help="where the FRI client listens")
    p.add_argument("--client-port", type=int, default=30200)
    p.add_argument("--bind-host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=0, help="local UDP port of the emulator (0: any)")
    p.add_argument("--version", choices=["1", "2.5", "2.7"], default="1")
    p.add_argument("--period-ms", type=float, default=5.0)
    p.add_argument("--receive-multiplier", type=int, default=1)
    p.add_argument("--stage-cycles", type=int, default=10)
    p.add_argument("--initial-q", default=None, help="the arm's joints at the start, comma-separated (rad)")
    p.add_argument("--loss", type=float, default=0.0, help="probability of dropping each datagram, both ways")
    p.add_argument("--duration", type=float, default=0.0, help="seconds to run (0: until interrupted)")
    p.add_argument("--json", default=None, help="write the log summary here at the end")
    p.add_argument("--records", default=None, help="write the per-message records here (.npz) at the end")
    p.add_argument("--realtime-priority", type=int, default=0,
                   help="SCHED_FIFO priority of the emulator (it stands for a real-time controller); 0: normal")
    args = p.parse_args(argv)
    if args.realtime_priority > 0:
        why = set_fifo(args.realtime_priority)
        if why is not None:
            print(f"emulator: SCHED_FIFO {args.realtime_priority} not permitted ({why}); normal scheduling",
                  file=sys.stderr, flush=True)
    emu = FriControllerEmulator((args.client_host, args.client_port), version=args.version,
                                send_period_ms=args.period_ms, receive_multiplier=args.receive_multiplier,
                                bind=(args.bind_host, args.port), stage_cycles=args.stage_cycles,
                                initial_q=None if args.initial_q is None else
                                np.array([float(v) for v in args.initial_q.split(",")]))
    emu.packet_loss = emu.reply_loss = args.loss
    print(f"FRI {args.version} emulator on {emu.address[0]}:{emu.address[1]} -> client "
          f"{args.client_host}:{args.client_port}, {args.period_ms} ms", flush=True)
    try:
        with emu:
            deadline = time.monotonic() + args.duration if args.duration > 0 else math.inf
            while time.monotonic() < deadline:
                time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))
    except KeyboardInterrupt:
        pass
    summary = emu.log.summary()
    summary.update(state=emu.state.name, quality=emu.quality.name, period_ms=args.period_ms, version=args.version,
                   kernel_timestamps=emu.kernel_timestamps)
    if args.records:
        rec = emu.log.records()
        rec["outcome"] = rec["outcome"].astype(str)
        np.savez_compressed(args.records, **rec)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(summary, f, indent=1)
    print(json.dumps({k: v for k, v in summary.items() if k != "state_changes"}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
