"""How a set of numbers was made: the git commit, the machine, the exact commands and their wall times.

``dpaftg eval`` appends one record per invocation to ``OUT/eval_runs.json`` (a resumed evaluation has several);
``dpaftg reproduce`` keeps its stages in ``OUT/timings.json``; the report joins them into ``provenance.json``
and the last section of ``tables.md``.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["append_run", "command_line", "git_state", "machine", "render_provenance"]


def git_state(cwd: str | Path = ".") -> dict[str, Any]:
    """The commit checked out in ``cwd`` and whether the tree has uncommitted changes (None outside git)."""
    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10, check=False)
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": bool(status) if status is not None else None}


def machine() -> dict[str, Any]:
    info: dict[str, Any] = {"platform": platform.platform(), "python": platform.python_version(),
                            "cpus": os.cpu_count()}
    with contextlib.suppress(OSError):  # not on every platform
        info["load_average"] = [round(x, 2) for x in os.getloadavg()]
    torch = sys.modules.get("torch")
    if torch is not None:
        info["torch"] = torch.__version__
    return info


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command as typed: ``dpaftg`` plus its arguments, shell-quoted."""
    args = list(sys.argv[1:] if argv is None else argv)
    return "dpaftg " + " ".join(shlex.quote(a) for a in args)


def append_run(path: Path, record: dict[str, Any]) -> list[dict[str, Any]]:
    """Append ``record`` (stamped with the time, commit and machine) to the JSON list at ``path``."""
    from dpaftg_ctrl.evaluation.runner import write_json

    runs: list[dict[str, Any]] = []
    if path.is_file():
        try:
            loaded = json.loads(path.read_text())
            runs = loaded if isinstance(loaded, list) else []
        except ValueError:
            runs = []
    runs.append({"when": time.strftime("%Y-%m-%d %H:%M:%S"), **git_state(), "machine": machine(), **record})
    write_json(path, runs)
    return runs


def render_provenance(prov: dict[str, Any]) -> list[str]:
    """The Markdown lines of the provenance section."""
    lines = []
    counts = prov.get("trials") or {}
    if counts and counts.get("found", 0) < counts.get("expected", 0):
        lines += [f"**Incomplete evaluation: {counts['found']} of {counts['expected']} trials finished.**", ""]
    git = prov.get("git") or {}
    if git.get("commit"):
        lines.append(f"Commit `{git['commit']}`" + (" (with uncommitted changes)" if git.get("dirty") else "")
                     + f", report written {prov.get('generated', '')}.")
    stages = prov.get("stages") or []
    if stages:
        lines += ["", "Pipeline stages (`dpaftg reproduce`, OUT/timings.json):", "",
                  "| stage | step | wall (min) | exit | command |", "|---|---|:-:|:-:|---|"]
        for s in stages:
            if s.get("step") == "note":
                continue
            lines.append(f"| {s.get('stage', '')} | {s.get('step', '')} | {s.get('minutes', '')} | "
                         f"{s.get('rc', '')} | `{s.get('command', '')}` |")
    runs = prov.get("eval_runs") or []
    if runs:
        lines += ["", "Evaluation invocations (OUT/eval_runs.json; a resumed evaluation has several):", "",
                  "| when | commit | wall (min) | trials run | taken from files | jobs | command |",
                  "|---|---|:-:|:-:|:-:|:-:|---|"]
        for r in runs:
            commit = (r.get("commit") or "")[:10] + ("+dirty" if r.get("dirty") else "")
            ran = "interrupted" if r.get("interrupted") else r.get("trials_run", "")
            lines.append(f"| {r.get('when', '')} | {commit} | {round(r.get('wall_s', 0.0) / 60.0, 2)} | "
                         f"{ran} | {r.get('trials_resumed', '')} | {r.get('jobs', '')} | "
                         f"`{r.get('command', '')}` |")
    return lines or ["(no provenance recorded)"]
