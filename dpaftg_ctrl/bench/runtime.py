"""``dpaftg bench runtime``: the 60 Hz loop with the planner running concurrently, in thread and process mode.

Reports period jitter p50/p99/max, overruns, the tick-cost breakdown (sensors + act + filter + monitor +
commands; physics of a simulated cell excluded and reported apart) and, in process mode, the plan hand-over
latency over zenoh between the planner-node process and this one. ``--soak S`` instead runs S seconds of
real time in process mode and reports the memory growth of the control, bridge and planner processes
with the overruns (``--soak-mode lockstep``: simulated time, memory only). JSON:
``{"thread": {...}, "process": {"jitter_ms": {"p50", "p99", "max"}, "overruns", "tick_cost_us": {"p50", "p99"},
"handover_ms": {"p50", "p99"}}}``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["register", "summarise"]

DEFAULT_CELL = "configs/cells/sim_pair.yaml"


def summarise(res: Any, handover: dict[str, float] | None = None) -> dict[str, Any]:
    s = res.stats
    out = {
        "ticks": res.ticks, "duration_s": res.duration, "aborted": res.aborted, "abort_reason": res.abort_reason,
        "jitter_ms": {k: s.get("jitter_ms", {}).get(k, float("nan")) for k in ("p50", "p99", "max")},
        "overruns": s["overruns"],
        "tick_cost_us": {k: s["tick_cost_us"][k] for k in ("p50", "p99", "max")},
        "stage_cost_us": {name: {"p50": v["p50"], "p99": v["p99"]} for name, v in s["stage_cost_us"].items()},
    }
    for key in ("overrun_causes", "steal_ms", "tick_total_us"):
        if key in s:
            out[key] = s[key]
    if "physics_ms" in s:
        out["physics_ms"] = {k: s["physics_ms"][k] for k in ("p50", "p99", "max")}
    if "plan_ms" in s:
        out["plan_ms"] = {k: s["plan_ms"][k] for k in ("p50", "p99")}
    if handover is not None:
        out["handover_ms"] = {k: handover[k] for k in ("p50", "p99", "max")}
    return out


def _print(mode: str, r: dict[str, Any]) -> None:
    j, c = r["jitter_ms"], r["tick_cost_us"]
    line = (f"{mode:8s} ticks {r['ticks']:6d}  jitter p50 {j['p50']:.3f} p99 {j['p99']:.3f} max {j['max']:.3f} ms  "
            f"overruns {r['overruns']}  tick cost p50 {c['p50']:.0f} p99 {c['p99']:.0f} us")
    if "handover_ms" in r:
        h = r["handover_ms"]
        line += f"  hand-over p50 {h['p50']:.3f} p99 {h['p99']:.3f} ms"
    if r["aborted"]:
        line += f"  STOPPED: {r['abort_reason']}"
    print(line, flush=True)
    print("         stages (us p50/p99): " + ", ".join(f"{k} {v['p50']:.0f}/{v['p99']:.0f}"
                                                       for k, v in r["stage_cost_us"].items()), flush=True)
    if "physics_ms" in r:
        p = r["physics_ms"]
        print(f"         simulated physics in the loop thread (not tick cost): p50 {p['p50']:.2f} p99 {p['p99']:.2f} "
              f"max {p['max']:.2f} ms", flush=True)
    _print_overruns(r)


def _print_overruns(r: dict[str, Any]) -> None:
    causes, steal = r.get("overrun_causes"), r.get("steal_ms")
    if causes or steal is not None:
        line = "         "
        if causes:
            worst = causes["worst"][0]
            line += (f"overruns: {causes['woke_late']} woke late, {causes['stalled']} stalled (the loop thread "
                     f"had the CPU < half the tick), {causes['computing']} computing; worst {worst['late_ms']:.1f} "
                     f"ms late (woke {worst['woke_late_ms']:.1f} ms late, tick {worst['wall_ms']:.1f} ms wall, "
                     f"{worst['cpu_ms']:.1f} ms on the CPU of which {worst['system_ms']:.1f} in the kernel, "
                     f"{worst['page_faults']} page faults, physics {worst['physics_ms']:.1f} ms); ")
        if steal is not None:
            line += f"host steal time during the run: {steal:.0f} ms"
        print(line, flush=True)
    stalls = r.get("machine_stalls")
    if stalls is not None:
        fifo = stalls["priority"] if stalls["fifo"] else "off"
        line = (f"         machine-stall probe (SCHED_FIFO {fifo}, above the loop): {stalls['count']} wake-ups > "
                f"{stalls['threshold_ms']:.0f} ms late, longest "
                f"{stalls['longest_ms']:.1f} ms")
        if causes and "machine" in causes:
            m = causes["machine"]
            line += f"; overruns during a machine stall {m['with_machine_stall']}, without one {m['without']}"
        print(line, flush=True)


def run_thread(cell_path: str, policy_spec: str, duration: float) -> dict[str, Any]:
    from dpaftg_ctrl.cell import Cell
    from dpaftg_ctrl.config.cell import load_cell_config
    from dpaftg_ctrl.policy_registry import load_policy
    from dpaftg_ctrl.runtime.realtime import RealtimeRunner

    cfg = load_cell_config(cell_path)
    cell = Cell.from_config(cfg)
    with cell:
        runner = RealtimeRunner(cell, load_policy(policy_spec, cfg), mode="thread")
        return summarise(runner.run(duration))


def run_process(cell_path: str, policy_spec: str, duration: float, *, soak: bool = False) -> dict[str, Any]:
    """Process mode: this process runs the control node (its zenoh session in the bus bridge when
    ``bus.io_process``), a ``dpaftg planner-node`` child plans. ``soak`` also samples the resident memory of
    the control, bridge and planner processes every 10 s."""
    from dpaftg_ctrl.bus.control import ControlNode
    from dpaftg_ctrl.bus.planner_child import wait_for_planner
    from dpaftg_ctrl.bus.session import free_tcp_endpoint, open_session
    from dpaftg_ctrl.cell import Cell
    from dpaftg_ctrl.config.cell import load_cell_config
    from dpaftg_ctrl.policy_registry import load_policy

    cfg = load_cell_config(cell_path)
    endpoint = free_tcp_endpoint()
    session = None if cfg.bus.io_process else open_session(cfg.bus, listen=(endpoint,), connect=())
    cell = Cell.from_config(cfg)
    child = None
    memory: dict[str, list[tuple[float, int]]] = {"control": [], "bridge": [], "planner": []}
    try:
        with cell:
            node = ControlNode.create(cell, load_policy(policy_spec, cfg), session, hold_on_plan_timeout=True,
                                      listen=(endpoint,), connect=())
            try:
                child = subprocess.Popen([sys.executable, "-m", "dpaftg_ctrl", "planner-node", "--cell", cell_path,
                                          "--policy", policy_spec, "--connect", endpoint], stdout=subprocess.PIPE,
                                         text=True)
                wait_for_planner(child, 60.0)
                pids = {"control": None, "planner": child.pid,
                        "bridge": getattr(getattr(node.telemetry, "_proc", None), "pid", None)}

                def on_tick(info: Any) -> bool:
                    if soak and info.index % 600 == 0:
                        for name, pid in pids.items():
                            if name == "control" or pid is not None:
                                memory[name].append((info.t, _rss_bytes(pid)))
                    return False

                res = node.runner.run(duration, on_tick=on_tick)
            finally:
                node.close()
        out = summarise(res, node.plans.handover.summary(1e3))
        out |= {"plans_received": node.plans.received, "plans_refused": node.plans.refused,
                "resumes": res.extra.get("resumes", 0), "bus_bridge": session is None,
                "realtime_priority": res.extra.get("realtime_priority", False),
                "telemetry_dropped": node.telemetry.dropped}
        if soak:
            out["memory"] = {name: _growth(samples, duration) for name, samples in memory.items() if samples}
        return out
    finally:
        if child is not None:
            child.terminate()
            child.wait(10)
        if session is not None:
            session.close()


def _growth(samples: list[tuple[float, int]], duration: float) -> dict[str, float]:
    """RSS after warm-up (the first sample at >= min(60 s, duration / 10)) against the last sample."""
    warm = next((rss for t, rss in samples if t >= min(60.0, duration / 10)), samples[0][1])
    end = samples[-1][1]
    return {"rss_warm_mb": warm / 2**20, "rss_end_mb": end / 2**20, "rss_growth_pct": 100.0 * (end - warm) / warm,
            "samples": len(samples)}


def _rss_bytes(pid: int | None = None) -> int:
    path = Path(f"/proc/{pid}/status") if pid is not None else Path("/proc/self/status")
    try:
        for line in path.read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def run_soak(cell_path: str, policy_spec: str, duration: float, mode: str) -> dict[str, Any]:
    """``mode`` "process": real time with the planner node (overruns count); "lockstep": simulated time as fast
    as it goes (memory only: a lockstep run has no deadlines to overrun)."""
    if mode == "process":
        return run_process(cell_path, policy_spec, duration, soak=True)
    from dpaftg_ctrl.cell import Cell
    from dpaftg_ctrl.config.cell import load_cell_config
    from dpaftg_ctrl.policy_registry import load_policy
    from dpaftg_ctrl.runtime.lockstep import LockstepRunner

    cfg = load_cell_config(cell_path)
    cell = Cell.from_config(cfg)
    samples: list[tuple[float, int]] = []
    with cell:
        runner = LockstepRunner(cell, load_policy(policy_spec, cfg), planner_latency=0.05)

        def on_tick(info: Any) -> bool:
            if info.index % 600 == 0:
                samples.append((info.t, _rss_bytes()))
            return False

        res = runner.run_episode(duration, seed=0, on_tick=on_tick)
    return {"sim_s": res.duration, "ticks": res.ticks, "aborted": res.aborted, "abort_reason": res.abort_reason,
            "memory": {"control": _growth(samples, duration)}}


def _probed(run: Callable[[], dict[str, Any]], duration: float, priority: int | None,
            enabled: bool) -> dict[str, Any]:
    """``run()`` with the machine-stall probe beside it; each logged overrun is then said to coincide with a
    stall of the machine or not (``overrun_causes.machine``)."""
    if not enabled:
        return run()
    from dpaftg_ctrl.bench.stall_probe import attribute_overruns, start_probe

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "stalls.json"
        proc = start_probe(duration + 300.0, out, priority)
        try:
            result = run()
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
        probe = json.loads(out.read_text()) if out.exists() else None
    if probe is None:
        return result
    stalls = probe.pop("stalls")
    result["machine_stalls"] = probe | {"count": len(stalls), "longest_ms": max((d for _, d in stalls), default=0.0)
                                        * 1e3}
    causes = result.get("overrun_causes")
    if causes:
        causes["machine"] = attribute_overruns(causes["log"], stalls)
    return result


def _cmd(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.config.cell import load_cell_config

    prio = load_cell_config(args.cell).runtime.realtime_priority
    probe_prio = None if prio is None else min(98, prio + 20)
    report: dict[str, Any] = {}
    if args.soak:
        report["soak"] = _probed(lambda: run_soak(args.cell, args.policy, args.soak, args.soak_mode), args.soak,
                                 probe_prio, args.stall_probe and args.soak_mode == "process")
        print(json.dumps({k: v for k, v in report["soak"].items() if k != "overrun_causes"}, indent=1), flush=True)
        if "overrun_causes" in report["soak"]:
            _print_overruns(report["soak"])
    else:
        for mode in args.modes:
            fn = run_thread if mode == "thread" else run_process
            report[mode] = _probed(lambda fn=fn: fn(args.cell, args.policy, args.duration), args.duration,
                                   probe_prio, args.stall_probe)
            _print(mode, report[mode])
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("runtime", help="60 Hz loop jitter, overruns, tick cost and zenoh plan hand-over")
    p.add_argument("--cell", default=DEFAULT_CELL, help=f"cell YAML (default {DEFAULT_CELL})")
    p.add_argument("--policy", default="expert", help="checkpoint directory or policy name (default expert)")
    p.add_argument("--duration", type=float, default=60.0, help="seconds per mode (acceptance: 300)")
    p.add_argument("--modes", nargs="+", choices=("thread", "process"), default=["thread", "process"])
    p.add_argument("--soak", type=float, default=None,
                   help="instead: one S-second run, memory growth of every process and overruns (acceptance: 1800)")
    p.add_argument("--soak-mode", choices=("process", "lockstep"), default="process",
                   help="soak in real time with the planner node (default) or in lockstep (memory only)")
    p.add_argument("--no-stall-probe", dest="stall_probe", action="store_false",
                   help="do not run the machine-stall probe beside the loop (dpaftg_ctrl/bench/stall_probe.py)")
    p.add_argument("--json", help="write the figures as JSON")
    p.set_defaults(func=_cmd)
