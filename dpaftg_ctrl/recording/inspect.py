"""Looking into an episode store (``dpaftg data info`` / ``dpaftg data plot``).

``store_info``: per episode its status (complete, or why not), source, shape, operator, duration, and per
stream the rows, the median rate, the span and the gaps (intervals longer than 1.5 median periods); for a
hand-guided recording also how many of the samples its device delivered were recorded, and how many a full
capture queue dropped, if any. ``plot_episode``: the joints of every arm, the chisel wrench with the task's
phases shaded in the colours of the expert's force plot (the paper's five phases: approach, chiseling, gripper
approach, chisel and peel, separation) where the episode is labelled, and a strip of camera frames; matplotlib
with the Agg backend (no display needed).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dpaftg_ctrl.recording.native import stream_rates

__all__ = ["PHASE_COLORS", "episode_info", "plot_episode", "store_info"]

# one colour per phase index (approach, chiseling, gripper approach, chisel and peel, separation), as in
# dpaftg sim's force_profile.png
PHASE_COLORS = ("#dddddd", "#ffe0b0", "#c8e6ff", "#ffd0d8", "#d8f5d0")
# a stream's device counter of delivered samples (dpaftg record keeps the devices' counters)
_DELIVERED = {"joints": "received", "wrench": "received", "camera": "frames", "gripper": "samples"}


def episode_info(store: Any, name: str) -> dict[str, Any]:
    ep = store.read(name)
    a = ep.attrs
    streams = stream_rates(ep)
    devices = (a.get("recording") or {}).get("devices", {})
    recorded = (a.get("recording") or {}).get("streams", {})
    for stream, row in streams.items():
        kind, _, dev = stream.partition("/")
        counter = _DELIVERED.get(kind)
        c = devices.get(dev)
        if counter and c and counter in c.get("end", {}) and counter in c.get("start", {}):
            row["delivered"] = int(c["end"][counter] - c["start"][counter])
        if "overflow" in recorded.get(stream, {}):
            row["lost"] = int(recorded[stream]["overflow"])  # dropped by a full capture queue
    spans = [r["end_s"] for r in streams.values() if "end_s" in r]
    duration = (streams["control"]["end_s"] - streams["control"]["start_s"]) if "control" in streams else (
        max(spans) - min(r["start_s"] for r in streams.values() if "start_s" in r) if spans else 0.0)
    status = a.get("status") or ("complete" if a.get("complete") else "incomplete")
    return {"episode": name, "complete": bool(a.get("complete")), "status": status,
            "source": a.get("source") or a.get("policy", ""), "shape": a.get("shape", ""),
            "operator": a.get("operator", ""), "notes": a.get("notes", ""), "seed": a.get("seed"),
            "duration_s": float(duration), "phase_names": a.get("phase_names", []), "streams": streams,
            "incomplete_reason": (a.get("recording") or {}).get("incomplete_reason") or a.get("incomplete_reason")}


def store_info(path: str | Path) -> dict[str, Any]:
    from dpaftg_ctrl.recording import EpisodeStore

    store = EpisodeStore(path, mode="r")
    eps = [episode_info(store, n) for n in store.episodes(include_incomplete=True)]
    done = [e for e in eps if e["complete"]]
    return {"path": str(path), "episodes": len(eps), "complete": len(done), "incomplete": len(eps) - len(done),
            "duration_s": float(sum(e["duration_s"] for e in done)),
            "shapes": sorted({e["shape"] for e in done if e["shape"]}),
            "sources": sorted({str(e["source"]) for e in done if e["source"]}), "episode_info": eps}


def format_info(info: dict[str, Any]) -> list[str]:
    lines = [f"{info['path']}: {info['episodes']} episodes ({info['complete']} complete, {info['incomplete']} "
             f"incomplete), {info['duration_s']:.1f} s complete in all; shapes {', '.join(info['shapes']) or '-'}; "
             f"sources {', '.join(info['sources']) or '-'}"]
    for e in info["episode_info"]:
        why = f" ({e['incomplete_reason']})" if e.get("incomplete_reason") else ""
        lines.append(f"{e['episode']}  {e['status'].upper() if not e['complete'] else e['status']}{why}  "
                     f"{e['source']}  shape {e['shape'] or '-'}  operator {e['operator'] or '-'}  "
                     f"{e['duration_s']:.2f} s" + (f"  notes: {e['notes']}" if e["notes"] else ""))
        for stream, r in e["streams"].items():
            rate = f"{r['rate_hz']:8.1f} Hz" if r.get("rate_hz") else "       - Hz"
            span = f"{r['start_s']:.3f}-{r['end_s']:.3f} s" if "start_s" in r else "empty"
            gaps = ""
            if r.get("gaps"):
                gaps = f", {r['gaps']} gaps (longest {r['longest_gap_s']:.3f} s at {r['gap_at_s'][0]:.3f} s)"
            elif "gaps" in r:
                gaps = ", no gaps"
            got = f"; recorded {r['rows']} of {r['delivered']} delivered" if "delivered" in r else ""
            if r.get("lost"):
                got += f"; {r['lost']} LOST (capture queue full)"
            lines.append(f"    {stream:<24} {r['rows']:7d} rows {rate}  {span}{gaps}{got}")
    return lines


def plot_episode(store_path: str | Path, name: str, out: str | Path, frames: int = 6) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dpaftg_ctrl.recording import EpisodeStore

    store = EpisodeStore(store_path, mode="r")
    ep = store.read(name)
    a = ep.attrs
    robots = list(a.get("robot_order", []))
    dofs = [int(d) for d in a.get("dofs", [])]
    cams = [c for c in a.get("camera_order", []) if f"camera/{c}" in ep.streams]
    sensors = [s for s in a.get("force_sensor_order", [])]
    ctrl = ep["control"] if "control" in ep.streams else None
    n_rows = len(robots) + 1 + len(cams)
    ratios = [1.0] * (len(robots) + 1) + [0.8] * len(cams)
    fig = plt.figure(figsize=(11, 2.2 * len(robots) + 2.6 + 1.4 * len(cams)), dpi=100)
    grid = fig.add_gridspec(n_rows, frames, height_ratios=ratios)
    col = 0
    first_ax = None
    for i, (robot, dof) in enumerate(zip(robots, dofs, strict=True)):
        ax = fig.add_subplot(grid[i, :], sharex=first_ax)
        first_ax = first_ax or ax
        if f"joints/{robot}" in ep.streams:
            j = ep[f"joints/{robot}"]
            t, q = j["t"], j["q"]
        elif ctrl is not None:
            t, q = ctrl["t"], ctrl["q"][:, col:col + dof]
        else:
            t, q = np.zeros(0), np.zeros((0, dof))
        col += dof
        for k in range(q.shape[1]):
            ax.plot(t, q[:, k], lw=0.8, label=f"q{k + 1}")
        ax.set_ylabel(f"{robot}\nq (rad)")
        ax.legend(loc="upper right", fontsize=6, ncol=7)
    ax = fig.add_subplot(grid[len(robots), :], sharex=first_ax)
    _shade_phases(ax, ctrl, list(a.get("phase_names", [])))
    if sensors and f"wrench/{sensors[0]}" in ep.streams:
        w = ep[f"wrench/{sensors[0]}"]
        t, force = w["t"], w["force"]
    elif ctrl is not None and ctrl["wrench"].shape[1] >= 3:
        t, force = ctrl["t"], ctrl["wrench"][:, :3]
    else:
        t, force = np.zeros(0), np.zeros((0, 3))
    for k, lab in enumerate(("$F_x$", "$F_y$", "$F_z$")):
        ax.plot(t, force[:, k], lw=0.7, label=lab)
    ax.set_ylabel(f"{sensors[0] if sensors else 'wrench'}\nF (N)")
    ax.set_xlabel("t (s)")
    ax.legend(loc="upper left", fontsize=7, ncol=8)
    for r, cam in enumerate(cams):
        c = ep[f"camera/{cam}"]
        idx = np.unique(np.linspace(0, len(c["t"]) - 1, frames).round().astype(int)) if len(c["t"]) else []
        for m, k in enumerate(idx):
            cax = fig.add_subplot(grid[len(robots) + 1 + r, m])
            cax.imshow(c["color"][k])
            cax.set_xticks([])
            cax.set_yticks([])
            cax.set_title(f"{c['t'][k]:.2f} s", fontsize=7)
            if m == 0:
                cax.set_ylabel(cam, fontsize=7)
    fig.suptitle(f"{name}: {a.get('source') or a.get('policy', '')}, shape {a.get('shape') or '-'}")
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out)
    plt.close(fig)
    return out


def _shade_phases(ax: Any, ctrl: dict[str, np.ndarray] | None, names: list[str]) -> None:
    """Shade every run of ticks in one labelled phase (-1: unlabelled, not shaded)."""
    if ctrl is None or "phase" not in ctrl or not len(ctrl["t"]):
        return
    phase, t = np.asarray(ctrl["phase"]), np.asarray(ctrl["t"])
    cuts = np.flatnonzero(np.diff(phase)) + 1
    labelled: set[int] = set()
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(phase)], strict=True):
        i = int(phase[a])
        if i < 0:
            continue
        label = None
        if i not in labelled:
            labelled.add(i)
            label = names[i].replace("_", " ") if i < len(names) else f"phase {i}"
        end = t[b] if b < len(t) else t[-1]
        ax.axvspan(t[a], end, color=PHASE_COLORS[i % len(PHASE_COLORS)], lw=0, label=label)
