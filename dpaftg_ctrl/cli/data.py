"""``dpaftg data info STORE`` and ``dpaftg data plot STORE --episode N``: what an episode store holds.

``info``: episodes (complete or not, and why), durations, per stream its rows, rate, span and gaps, and for a
hand-guided recording the samples its device delivered against those recorded; ``--json`` writes it all.
``plot``: joints, the chisel wrench with the task's phases shaded where labelled, a camera strip
(dpaftg_ctrl.recording.inspect).
``merge``: the complete episodes of several stores copied into one (e.g. clean and DART-style demonstrations
for one training run); an episode with the same shape, seed, disturbance and expert strategy as one already
there is skipped.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _name(store: str, which: str | None) -> str:
    from dpaftg_ctrl.cli import CommandError
    from dpaftg_ctrl.recording import EpisodeStore

    names = EpisodeStore(store, mode="r").episodes(include_incomplete=True)
    if not names:
        raise CommandError(f"dpaftg data: no episode in {store}")
    if which is None:
        return names[-1]
    name = f"episode_{int(which):06d}" if which.isdigit() else which
    if name not in names:
        raise CommandError(f"dpaftg data: no episode '{which}' in {store} (have {names[:10]}"
                           f"{' ...' if len(names) > 10 else ''})")
    return name


def cmd_info(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.recording.inspect import format_info, store_info

    try:
        info = store_info(args.store)
    except (FileNotFoundError, ValueError) as exc:
        print(f"dpaftg data info: {exc}", file=sys.stderr)
        return 2
    if args.episode is not None:
        name = _name(args.store, args.episode)
        info["episode_info"] = [e for e in info["episode_info"] if e["episode"] == name]
    print("\n".join(format_info(info)))
    if args.json:
        Path(args.json).write_text(json.dumps(info, indent=1))
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.recording.inspect import plot_episode

    try:
        name = _name(args.store, args.episode)
    except (FileNotFoundError, ValueError) as exc:
        print(f"dpaftg data plot: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out or f"{name}.png")
    plot_episode(args.store, name, out, frames=args.frames)
    print(f"{name} -> {out}")
    return 0


def _key(attrs: dict) -> tuple:
    """What makes two recordings the same demonstration: the world (shape, seed), the disturbance, and the
    expert's per-episode strategy (the same draw with another standoff or approach is another demonstration)."""
    window = attrs.get("command_disturbance_window")
    strategy = attrs.get("strategy")
    return (attrs.get("shape"), attrs.get("seed"), attrs.get("command_disturbance_std"),
            tuple(window) if window is not None else None, attrs.get("press_disturbance_std"),
            attrs.get("press_disturbance_direction"),
            json.dumps(strategy, sort_keys=True) if strategy is not None else None)


def cmd_merge(args: argparse.Namespace) -> int:
    from dpaftg_ctrl.recording import EpisodeStore

    try:
        sources = [EpisodeStore(s, mode="r") for s in args.stores]
    except (FileNotFoundError, ValueError) as exc:
        print(f"dpaftg data merge: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    if any(out.resolve() == s.path.resolve() for s in sources):
        print(f"dpaftg data merge: {out} is one of the sources", file=sys.stderr)
        return 2
    dest = EpisodeStore(out, mode="a")
    have = {_key(dict(dest.read(n).attrs)) for n in dest.episodes()}
    copied = skipped = 0
    for src in sources:
        for name in src.episodes():
            key = _key(dict(src.read(name).attrs))
            if key[1] is not None and key in have:
                skipped += 1
                continue
            dest.copy_episode(src, name)
            have.add(key)
            copied += 1
        for name, why in src.skipped.items():
            print(f"dpaftg data merge: {src.path}/{name} not copied: {why}", file=sys.stderr)
    print(f"{copied} episodes -> {out} ({len(dest)} in all" + (f", {skipped} already there)" if skipped else ")"))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from dpaftg_ctrl.cli import command_group

    dsub = command_group(sub, "data", "look into an episode store")
    i = dsub.add_parser("info", help="episodes, durations, rates, streams, gaps")
    i.add_argument("store")
    i.add_argument("--episode", help="only this episode (index or name)")
    i.add_argument("--json", help="also write the figures as JSON")
    i.set_defaults(func=cmd_info)
    p = dsub.add_parser("plot", help="joints, wrench with the phases, camera strip of one episode (PNG)")
    p.add_argument("store")
    p.add_argument("--episode", help="index or name (default: the last)")
    p.add_argument("--out", help="PNG path (default: <episode>.png)")
    p.add_argument("--frames", type=int, default=6, help="camera frames per camera in the strip")
    p.set_defaults(func=cmd_plot)
    m = dsub.add_parser("merge", help="copy the complete episodes of several stores into one")
    m.add_argument("stores", nargs="+", help="source episode stores")
    m.add_argument("--out", required=True, help="destination store (created, or appended to)")
    m.set_defaults(func=cmd_merge)
