"""The live view (``dpaftg view``): telemetry of a running cell as text, or a saved recording, headless.

Live: subscribes to ``<prefix>/<cell>/**`` and prints, a few times a second, each robot's joints, each
sensor's force, the active skill, plan age, flags, and every safety event as it arrives. Saved: summarises an
episode of a zarr store and, with ``--plot``, writes a PNG (matplotlib, Agg backend: no display needed).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from dpaftg_ctrl.bus.codec import (
    STATUS_FILTER_ACTIVE,
    STATUS_HOLDING,
    STATUS_STOPPED,
    DecodeError,
    EventMsg,
    JointStateMsg,
    StatusMsg,
    WrenchMsg,
    decode,
)
from dpaftg_ctrl.bus.keys import Keys
from dpaftg_ctrl.errors import InputError

__all__ = ["LiveState", "recorded_episode", "show_live", "show_recording"]


class LiveState:
    """The newest telemetry of one cell, filled by subscriber callbacks."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys
        self.lock = threading.Lock()
        self.joints: dict[str, np.ndarray] = {}
        self.forces: dict[str, float] = {}
        self.status: StatusMsg | None = None
        self.events: list[str] = []
        self.refused = 0

    def on_sample(self, sample: Any) -> None:
        try:
            _topic, device = self.keys.topic(str(sample.key_expr))
            msg = decode(sample.payload.to_bytes())
        except (DecodeError, ValueError):
            self.refused += 1
            return
        with self.lock:
            if isinstance(msg, JointStateMsg):
                self.joints[device] = msg.q
            elif isinstance(msg, WrenchMsg):
                self.forces[device] = float(np.linalg.norm(msg.wrench[:3]))
            elif isinstance(msg, StatusMsg):
                self.status = msg
            elif isinstance(msg, EventMsg):
                e = msg.event
                self.events.append(f"[{e.stamp:9.3f}] {e.severity.name:7s} {e.kind.value} {e.source}: {e.message}")

    def line(self) -> str:
        with self.lock:
            parts = []
            st = self.status
            if st is not None:
                flags = "".join(name for bit, name in ((STATUS_STOPPED, " STOPPED"), (STATUS_HOLDING, " HOLDING"),
                                                       (STATUS_FILTER_ACTIVE, " filter")) if st.flags & bit)
                parts.append(f"t {st.stamp:8.3f} tick {st.tick} skill {st.skill} plan v{st.plan_version} "
                             f"age {st.plan_age * 1e3:.0f} ms cost {st.tick_cost * 1e6:.0f} us{flags}")
            for name, q in self.joints.items():
                parts.append(f"{name} q [{' '.join(f'{v:+.2f}' for v in q)}]")
            for name, f in self.forces.items():
                parts.append(f"{name} |F| {f:.1f} N")
            return " | ".join(parts) if parts else "(no telemetry yet)"

    def take_events(self) -> list[str]:
        with self.lock:
            out, self.events = self.events, []
            return out


def show_live(cfg: Any, connect: list[str] | None, duration: float | None, period: float = 0.5) -> int:
    from dpaftg_ctrl.bus.session import open_session

    keys = Keys(cfg.bus.key_prefix, cfg.name)
    state = LiveState(keys)
    overrides = {"listen": (), "connect": tuple(connect)} if connect else {}
    session = open_session(cfg.bus, **overrides)
    sub = session.declare_subscriber(keys.all, state.on_sample)
    t0 = time.monotonic()
    try:
        while duration is None or time.monotonic() - t0 < duration:
            time.sleep(period)
            for ev in state.take_events():
                print(ev, flush=True)
            print(state.line(), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        sub.undeclare()
        session.close()
    return 0


def recorded_episode(path: Path, episode: str | None) -> tuple[str, Any]:
    """The named complete episode of a store, or its newest one (what ``dpaftg view --recording`` shows)."""
    from dpaftg_ctrl.recording import EpisodeStore

    store = EpisodeStore(path, mode="r")
    names = store.episodes()
    if not names:
        raise InputError(f"no complete episode in {path}")
    name = episode or names[-1]
    if name not in names:
        raise InputError(f"no complete episode '{name}' in {path} (have {names})")
    return name, store.read(name)


def show_recording(path: Path, episode: str | None, plot: str | None) -> int:
    name, ep = recorded_episode(path, episode)
    attrs = ep.attrs
    print(f"{path} {name}: cell {attrs.get('cell')} policy {attrs.get('policy')} seed {attrs.get('seed')}")
    for stream in ep.streams:
        data = ep[stream]
        t = data["t"]
        span = f"{t[0]:.3f}..{t[-1]:.3f} s" if t.size else "empty"
        print(f"  {stream}: {t.size} rows, {span}, fields {sorted(k for k in data if k != 't')}")
    if "control" in ep.streams:
        ctrl = ep["control"]
        skills = ctrl["skill"]
        changes = int(np.count_nonzero(np.diff(skills))) if skills.size > 1 else 0
        print(f"  skills used {sorted(set(skills.tolist()))}, {changes} switches")
        if ctrl["wrench"].size:
            fz = np.linalg.norm(ctrl["wrench"][:, :3], axis=1)
            print(f"  |F| max {fz.max():.1f} N, mean {fz.mean():.1f} N")
        filtered = np.any(np.abs(ctrl["action"] - ctrl["command"]) > 1e-9, axis=1)
        print(f"  the filter changed {int(filtered.sum())} of {filtered.size} commands")
    for ev in attrs.get("events", []):
        print(f"  event [{ev['stamp']:.3f}] {ev['severity']} {ev['kind']} {ev['source']}: {ev['message']}")
    metrics = attrs.get("metrics", {})
    if metrics:
        print(f"  metrics: { {k: v for k, v in metrics.items() if k != 'timing'} }")
    if plot:
        _plot(ep, Path(plot))
        print(f"  wrote {plot}")
    return 0


def _plot(ep: Any, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ctrl = ep["control"]
    t = ctrl["t"]
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    axes[0].plot(t, ctrl["q"], lw=0.8)
    axes[0].set_ylabel("q (rad)")
    if ctrl["wrench"].size:
        axes[1].plot(t, np.linalg.norm(ctrl["wrench"][:, :3], axis=1), lw=0.8)
    axes[1].set_ylabel("|F| (N)")
    axes[2].step(t, ctrl["skill"], where="post")
    axes[2].set_ylabel("skill")
    axes[2].set_xlabel("t (s)")
    for ev in ep.attrs.get("events", []):
        for ax in axes:
            ax.axvline(ev["stamp"], color="r" if ev["severity"] == "STOP" else "orange", lw=0.8)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
