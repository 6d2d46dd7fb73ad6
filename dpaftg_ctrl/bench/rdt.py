"""``dpaftg bench rdt``: the ATI driver against its RDT emulator on loopback for N seconds.

Prints received, lost, late and dropped records, the measured rate and the inter-arrival period p50/p99/max
(receive thread), and writes them as JSON with ``--json``. The acceptance run is ``--seconds 60 --rate 1000``:
no lost samples expected on loopback.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def _run(args: argparse.Namespace) -> int:
    import numpy as np

    from dpaftg_ctrl.clock import WallClock
    from dpaftg_ctrl.devices import DeviceContext
    from dpaftg_ctrl.refs import resolve
    from dpaftg_ctrl.registry import default_registry

    registry = default_registry()
    spec = registry.spec("force_sensor", "ati_netft")  # the driver through the registry, the emulator by name
    emulator_cls = resolve("dpaftg_ctrl.drivers.ati.emulator:AtiRdtEmulator")
    config_cls = registry.config_class("force_sensor", "ati_netft")
    with emulator_cls("127.0.0.1", 0, args.rate, noise=0.01) as emu:
        cfg = config_cls(name="bench_ft", robot="arm", host="127.0.0.1", port=emu.port, bind_host="127.0.0.1",
                         calibration_xml=emu.xml_url, rate_hz=args.rate)
        sensor = resolve(spec.factory)(cfg, DeviceContext(clock=WallClock()))
        stamps: list[float] = []
        with sensor:
            t0 = time.monotonic()
            last = None
            while time.monotonic() - t0 < args.seconds:  # sample ages as a 1 kHz consumer would see them
                s = sensor.read()
                if s is not None and s is not last:
                    stamps.append(s.stamp)
                    last = s
                time.sleep(0.0005)
        health = sensor.health()  # after close: the receive thread has stopped, counters and sequence agree
    errors = dict(health.errors)
    detail = dict(health.detail)
    periods = np.diff(np.array(stamps)) if len(stamps) > 1 else np.zeros(1)
    # the emulator numbers records from 1 when the stream starts: the last sequence seen is what was sent while
    # the driver listened (records sent after close() are not the driver's to count)
    result = {"seconds": args.seconds, "rate_hz_target": args.rate, "sent_while_open": detail["rdt_sequence"],
              "received": errors["received"],
              "lost": errors["lost"], "late": errors["late"], "dropped": detail["dropped"],
              "rate_hz": detail["rate_hz"], "period_p50_ms": 1e3 * detail["period_p50_s"],
              "period_p99_ms": 1e3 * detail["period_p99_s"], "reader_period_max_ms": 1e3 * float(periods.max())}
    for key, value in result.items():
        print(f"{key:>22}: {value:.3f}" if isinstance(value, float) else f"{key:>22}: {value}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    ok = result["lost"] == 0 and result["received"] == result["sent_while_open"]
    print("PASS: no lost samples" if ok else "FAIL: samples lost", file=sys.stdout if ok else sys.stderr)
    return 0 if ok else 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rdt", help="ATI RDT receive rate and loss against the emulator on loopback")
    p.add_argument("--seconds", type=float, default=5.0, help="duration (acceptance: 60)")
    p.add_argument("--rate", type=float, default=1000.0, help="RDT rate (Hz)")
    p.add_argument("--json", default=None)
    p.set_defaults(func=_run)
