"""``dpaftg bench reaction``: how fast each method's commanded joint velocities answer a force transient, and
the force overshoot that follows -- the paper's argument (a 60 Hz force-conditioned fast loop against
open-loop action chunks) as a number, every method in one run on the same seeds.

Two transients (``dpaftg_ctrl.bench.transient`` has the method):

- an injected step: from a trigger tick during chiseling (``--settle`` s after the chisel first pressed with at
  least ``--contact-force``, at a tick where it presses so) every reading of the chisel F/T gets ``--step`` N
  more along the force it measures (the mean of its last 0.1 s; its z axis under 1 N), for the rest of the
  window. Only the reading changes, not the world: the force overshoot is what the policy's answer does to the
  real contact force;
- a real bond release: the world's own event; its counterfactual run holds the measured wrench at its last
  pre-release reading.

Reaction time: ticks from the first tick that sees the transient to the first tick whose commanded joint
velocities (the policy's nominal command, before the shield, both arms) differ from the counterfactual run's by
more than ``--threshold`` rad/s on any joint; "> window" when they never do within ``--window`` s. Overshoot:
peak chisel force over the window minus the force just before the transient (N); for injections also the peak
minus the unperturbed run's peak over the same window. Median and quartiles over the seeds and transients.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from dpaftg_ctrl.config.cell_config import CellConfig

DEFAULT_METHODS = {"Expert": "expert", "DPA-FTG": "dpaftg", "RDP": "runs/rdp", "DP w/ Force": "runs/dp_force",
                   "DP-Vanilla": "runs/dp", "BC": "runs/bc"}
SENSOR_DEFAULT = None  # the cell's first force sensor


def _parse_methods(items: list[str] | None, protocol: str | None) -> dict[str, str]:
    """NAME=SPEC or SPEC (named by itself); a protocol's methods and ablations; else the defaults."""
    methods: dict[str, str] = {}
    if protocol:
        from dpaftg_ctrl.evaluation.protocol import load_protocol

        p = load_protocol(protocol)
        methods.update({"Expert": "expert", **p.entries})
    for item in items or []:
        name, sep, spec = item.partition("=")
        methods[name if sep else item] = spec if sep else item
    return methods or dict(DEFAULT_METHODS)


def _load(methods: dict[str, str], cfg: CellConfig, explicit: bool) -> tuple[dict[str, Any], list[str]]:
    """Each method's policy (None: built by name per session); a checkpoint path that does not exist is
    skipped with a message, anything else that fails to load stops the command before anything runs."""
    from dpaftg_ctrl.evaluation.runner import load_entry_policy

    loaded: dict[str, Any] = {}
    skipped = []
    for name, spec in methods.items():
        looks_like_path = "/" in spec or spec.startswith(".")
        if looks_like_path and not Path(spec).exists():
            skipped.append(f"{name}: no checkpoint at {spec} (skipped; train it with `dpaftg train`)")
            continue
        try:
            loaded[name] = load_entry_policy(spec, cfg, {})
        except (ValueError, KeyError, OSError) as exc:
            if not explicit and name in DEFAULT_METHODS:
                skipped.append(f"{name}: {exc} (skipped)")
                continue
            raise ValueError(f"{name} ({spec}): {exc}") from None
    return loaded, skipped


def _quartiles(values: list[float]) -> dict[str, Any]:
    """Median and quartiles; a value of +inf (no reaction within the window) counts as the slowest."""
    if not values:
        return {"median": None, "p25": None, "p75": None, "n": 0}
    arr = np.asarray(values, dtype=np.float64)
    q = np.percentile(arr, [25, 50, 75], method="lower" if np.isinf(arr).any() else "linear")
    return {"median": float(q[1]), "p25": float(q[0]), "p75": float(q[2]), "n": len(values)}


class ReactionBench:
    """Runs the reference, injection and release runs of every seed of one method (see the module doc)."""

    def __init__(self, args: argparse.Namespace, cfg: CellConfig) -> None:
        self.args = args
        self.dt = 1.0 / cfg.rates.control_hz
        self.window = max(1, round(args.window / self.dt))
        self.sensor = args.sensor or next(iter(s.name for s in cfg.force_sensors))

    def _session(self, spec: str, policy: Any, shape: str) -> Any:
        from dpaftg_ctrl.runtime.session import SimSession

        return SimSession(self.args.cell, spec if policy is None else policy, shape)

    def _trace(self, spec: str, policy: Any, shape: str, seed: int, **kw: Any) -> Any:
        from dpaftg_ctrl.bench.transient import run_trace

        session = self._session(spec, policy, shape)
        try:
            return run_trace(session, seed, planner_latency=self.args.planner_latency, sensor=self.sensor, **kw)
        finally:
            session.close()

    def _reference(self, spec: str, policy: Any, shape: str, seed: int, index: int
                   ) -> tuple[Any, list[int], list[int]]:
        """The unperturbed run of the ``index``-th seed, its injection ticks and its release ticks."""
        from dpaftg_ctrl.bench.transient import find_releases, find_triggers, fixed_triggers

        a = self.args
        spacing = max(1, round(a.spacing / self.dt))

        def triggers(tr: Any) -> list[int]:
            if a.trigger_time is not None:
                ks = fixed_triggers(round(a.trigger_time / self.dt), spacing=spacing, count=a.injections,
                                    stagger=a.stagger, index=index)
                return [k for k in ks if k < tr.ticks]
            return find_triggers(tr, contact_n=a.contact_force, settle_s=a.settle,
                                 spacing_s=(spacing + a.stagger) * self.dt, count=a.injections)

        def stop(tr: Any) -> bool:  # end once every transient has its window behind it
            if tr.ticks % 6:
                return False
            ks = triggers(tr)
            rs = find_releases(tr, count=a.releases) if a.releases else []
            return len(ks) >= a.injections and len(rs) >= a.releases and \
                tr.ticks > max(ks + rs) + self.window + 1

        ref = self._trace(spec, policy, shape, seed, max_duration=a.max_duration, stop=stop)
        return ref, triggers(ref), (find_releases(ref, count=a.releases) if a.releases else [])

    def _step_vector(self, ref: Any, k0: int) -> np.ndarray:
        recent = np.array(ref.measured[max(0, k0 - max(1, round(0.1 / self.dt))):k0])[:, :3]
        f = recent.mean(axis=0)
        norm = float(np.linalg.norm(f))
        direction = f / norm if norm >= 1.0 else np.array([0.0, 0.0, 1.0])
        return np.concatenate([self.args.step * direction, np.zeros(3)])

    def measure(self, name: str, spec: str, policy: Any) -> dict[str, Any]:
        from dpaftg_ctrl.bench.transient import overshoot, reaction_ticks

        a = self.args
        shapes = [s.strip() for s in a.shapes.split(",") if s.strip()]
        injections, releases, seeds = [], [], []
        for i in range(a.seeds):
            seed, shape = a.seed + i, shapes[i % len(shapes)]
            ref, ks, rs = self._reference(spec, policy, shape, seed, i)
            seeds.append({"seed": seed, "shape": shape, "ticks": ref.ticks, "triggers": ks, "releases": rs,
                          "aborted": ref.aborted, "abort_reason": ref.abort_reason})
            ref_cmd = ref.commands()
            for k0 in ks:
                step = self._step_vector(ref, k0)

                def arm(k: int, tap: Any, tr: Any, k0: int = k0, step: np.ndarray = step) -> None:
                    if k == k0:
                        tap.offset = step

                run = self._trace(spec, policy, shape, seed, max_duration=(k0 + self.window + 2) * self.dt,
                                  arm=arm, stop=lambda tr, k0=k0: tr.ticks > k0 + self.window)
                ticks, same = reaction_ticks(ref_cmd, run.commands(), k0, threshold=a.threshold,
                                             window=self.window)
                peak_run = max(run.force[k0:k0 + self.window + 1], default=None)
                peak_ref = max(ref.force[k0:k0 + self.window + 1], default=None)
                injections.append({
                    "seed": seed, "shape": shape, "tick": k0, "t": round(ref.t[k0], 4),
                    "step_n": [round(float(x), 3) for x in step[:3]], "deterministic": same,
                    "reaction_ticks": ticks, "overshoot_n": _r(overshoot(run.force, k0, self.window)),
                    "peak_vs_unperturbed_n": _r(peak_run - peak_ref if peak_run is not None and
                                                peak_ref is not None else None),
                    "force_before_n": _r(ref.force[k0 - 1]), "aborted": run.aborted})
            for k0 in rs:
                hold = np.array(ref.measured[k0 - 1])

                def arm_hold(k: int, tap: Any, tr: Any, k0: int = k0, hold: np.ndarray = hold) -> None:
                    if k == k0:
                        tap.hold = hold

                run = self._trace(spec, policy, shape, seed, max_duration=(k0 + self.window + 2) * self.dt,
                                  arm=arm_hold, stop=lambda tr, k0=k0: tr.ticks > k0 + self.window)
                ticks, same = reaction_ticks(run.commands(), ref_cmd, k0, threshold=a.threshold,
                                             window=self.window)
                releases.append({"seed": seed, "shape": shape, "tick": k0, "t": round(ref.t[k0], 4),
                                 "deterministic": same, "reaction_ticks": ticks,
                                 "overshoot_n": _r(overshoot(ref.force, k0, self.window)),
                                 "force_before_n": _r(ref.force[k0 - 1])})
        return {"name": name, "policy": spec, "seeds": seeds, "injections": injections, "releases": releases,
                "injected": self._summary(injections), "released": self._summary(releases)}

    def _summary(self, items: list[dict[str, Any]]) -> dict[str, Any]:
        valid = [x for x in items if x["deterministic"]]
        ticks = [math.inf if x["reaction_ticks"] is None else float(x["reaction_ticks"]) for x in valid]
        out = {"transients": len(items), "valid": len(valid),
               "reacted": sum(x["reaction_ticks"] is not None for x in valid),
               "reaction_ticks": _quartiles(ticks),
               "overshoot_n": _quartiles([x["overshoot_n"] for x in valid if x["overshoot_n"] is not None])}
        if items and "peak_vs_unperturbed_n" in items[0]:
            out["peak_vs_unperturbed_n"] = _quartiles([x["peak_vs_unperturbed_n"] for x in valid
                                                       if x["peak_vs_unperturbed_n"] is not None])
        q = out["reaction_ticks"]
        out["reaction_ms"] = {k: (None if q[k] is None else q[k] * self.dt * 1000.0) for k in ("median", "p25",
                                                                                               "p75")}
        return out


def _num(v: float | None) -> str:
    return "NA" if v is None else ("> window" if math.isinf(v) else f"{v:g}")


def _r(v: float | None, digits: int = 3) -> float | None:
    return None if v is None else round(float(v), digits)


def _ticks_cell(q: dict[str, Any], window: int) -> str:
    def one(v: float | None) -> str:
        if v is None:
            return "NA"
        return f">{window}" if math.isinf(v) else f"{v:g}"

    if q["median"] is None:
        return "NA"
    return f"{one(q['median'])} [{one(q['p25'])}, {one(q['p75'])}]"


def _force_cell(q: dict[str, Any]) -> str:
    if q is None or q["median"] is None:
        return "NA"
    return f"{q['median']:.1f} [{q['p25']:.1f}, {q['p75']:.1f}]"


def render_table(report: dict[str, Any]) -> str:
    w = report["settings"]["window_ticks"]
    lines = ["| Method | injected: reaction (ticks) median [IQR] | reacted | overshoot (N) | peak vs unperturbed (N) "
             "| release: reaction (ticks) | reacted | overshoot (N) |",
             "|---|:-:|:-:|:-:|:-:|:-:|:-:|:-:|"]
    for m in report["methods"]:
        inj, rel = m["injected"], m["released"]
        lines.append(f"| {m['name']} | {_ticks_cell(inj['reaction_ticks'], w)} | {inj['reacted']}/{inj['valid']} "
                     f"| {_force_cell(inj['overshoot_n'])} | {_force_cell(inj.get('peak_vs_unperturbed_n'))} | "
                     f"{_ticks_cell(rel['reaction_ticks'], w)} | {rel['reacted']}/{rel['valid']} | "
                     f"{_force_cell(rel['overshoot_n'])} |")
    return "\n".join(lines)


def acceptance(report: dict[str, Any], full: str = "DPA-FTG", rivals: tuple[str, ...] = ("RDP", "DP w/ Force",
                                                                                         "DP-Vanilla")
               ) -> dict[str, Any]:
    """Issue 11's line: the full method's median reaction to an injected step is at most two control ticks and
    below each open-loop rival's in the same run (None where a method or its figure is missing)."""
    med = {m["name"]: m["injected"]["reaction_ticks"]["median"] for m in report["methods"]}
    ours = med.get(full)
    out: dict[str, Any] = {"method": full, "median_ticks": ours,
                           "at_most_two_ticks": None if ours is None else bool(ours <= 2)}
    out["below"] = {r: (None if ours is None or med.get(r) is None else bool(ours < med[r])) for r in rivals}
    return out


def cmd_bench_reaction(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.config import load_cell_config
    from dpaftg_ctrl.config.errors import ConfigError

    try:
        cfg = load_cell_config(args.cell)
        if cfg.simulation is None:
            raise ValueError(f"{args.cell}: not a simulated cell (no 'simulation' section)")
        methods = _parse_methods(args.policy, args.protocol)
        loaded, skipped = _load(methods, cfg, explicit=bool(args.policy or args.protocol))
    except (ConfigError, OSError, ValueError) as exc:
        print(f"dpaftg bench reaction: {exc}", file=sys.stderr)
        return 2
    for line in skipped:
        print(line)
    bench = ReactionBench(args, cfg)
    report: dict[str, Any] = {
        "cell": args.cell, "settings": {
            "control_hz": cfg.rates.control_hz, "tick_ms": round(bench.dt * 1000, 3), "threshold_rad_s":
            args.threshold, "window_s": args.window, "window_ticks": bench.window, "step_n": args.step,
            "contact_force_n": args.contact_force, "settle_s": args.settle, "trigger_time_s": args.trigger_time,
            "stagger_ticks": args.stagger,
            "injections_per_seed": args.injections, "releases_per_seed": args.releases, "seeds": args.seeds,
            "seed": args.seed, "shapes": args.shapes, "planner_latency_s": args.planner_latency,
            "sensor": bench.sensor, "max_duration_s": args.max_duration},
        "skipped": skipped, "methods": []}
    from dpaftg_ctrl.evaluation.runner import one_torch_thread

    for name, policy in loaded.items():
        t0 = time.perf_counter()
        with one_torch_thread():  # simulated time is what is measured; one thread keeps the runs cheap
            m = bench.measure(name, methods[name], policy)
        m["wall_s"] = round(time.perf_counter() - t0, 2)
        report["methods"].append(m)
        inj = m["injected"]
        print(f"{name}: {inj['transients']} injected steps ({inj['valid']} valid, {inj['reacted']} answered), "
              f"{m['released']['transients']} releases; {m['wall_s']:.1f} s", flush=True)
    print()
    print(f"Reaction: first tick whose commanded joint velocities differ from the counterfactual run's by more "
          f"than {args.threshold:g} rad/s (0 = the tick that first saw the transient; 1 tick = "
          f"{bench.dt * 1000:.1f} ms); window {bench.window} ticks; injected step {args.step:g} N.")
    print(render_table(report))
    report["acceptance"] = acc = acceptance(report)
    below = ", ".join(f"{r} {'yes' if v else 'no' if v is not None else 'NA'}" for r, v in acc["below"].items())
    two = acc["at_most_two_ticks"]
    print(f"{acc['method']}: median reaction {_num(acc['median_ticks'])} ticks to an injected step; at most two: "
          f"{'NA' if two is None else 'yes' if two else 'no'}; below: {below}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(_finite(report), indent=1, allow_nan=False))
        print(f"-> {args.json}")
    return 0


def _finite(v: Any) -> Any:
    """JSON has no infinity: "no reaction within the window" is written as null (the count says how many)."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reaction", help="each method's reaction time and force overshoot after a force transient "
                                        "(an injected wrench step, real bond releases)")
    p.add_argument("--cell", default="configs/cells/sim_pair.yaml")
    p.add_argument("--policy", action="append", metavar="NAME=SPEC",
                   help="a method: a registered name or a checkpoint directory, optionally named (repeatable); "
                        "default: the expert, the shipped DPA-FTG and runs/{rdp,dp_force,dp,bc} where they exist")
    p.add_argument("--protocol", default=None, help="take the methods and ablations of this eval protocol")
    p.add_argument("--seeds", type=int, default=3, help="seeds per method (the same for every method)")
    p.add_argument("--seed", type=int, default=100)
    p.add_argument("--shapes", default="square,circle,octagon", help="seed i runs on shape i mod len")
    p.add_argument("--injections", type=int, default=2, help="injected steps per seed")
    p.add_argument("--releases", type=int, default=2, help="bond-release bursts measured per seed")
    p.add_argument("--step", type=float, default=10.0, help="injected step along the measured force (N)")
    p.add_argument("--threshold", type=float, default=0.01,
                   help="a command differs when any joint differs by more than this (rad/s)")
    p.add_argument("--window", type=float, default=0.5, help="s after the transient to look for the reaction")
    p.add_argument("--contact-force", type=float, default=3.0, help="N of pressing that counts as chiseling")
    p.add_argument("--settle", type=float, default=0.3,
                   help="s after the chisel first pressed before the first injection")
    p.add_argument("--spacing", type=float, default=0.6, help="s between the injections of a seed")
    p.add_argument("--stagger", type=int, default=1,
                   help="ticks added to each gap between injections (and, with --trigger-time, to each seed's "
                        "first): 0.6 s is 36 ticks, a multiple of a 20 Hz and a 5 Hz loop's period, so without "
                        "it every injection lands at one phase of them")
    p.add_argument("--trigger-time", type=float, default=None,
                   help="inject at this simulated time instead of during chiseling (a policy that never makes "
                        "contact; diagnostics and tests)")
    p.add_argument("--max-duration", type=float, default=15.0, help="simulated s of the reference run at most")
    p.add_argument("--planner-latency", type=float, default=0.1,
                   help="s from observation to visible plan, fixed so that the runs are deterministic")
    p.add_argument("--sensor", default=SENSOR_DEFAULT, help="the F/T sensor to tap (default: the cell's first)")
    p.add_argument("--json", default=None, help="write the figures (per transient and summaries) to this file")
    p.set_defaults(func=cmd_bench_reaction)
