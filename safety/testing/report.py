"""The verify-shield report: JSON for machines, markdown for the safety reviewer, the same figures in both."""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import Any

from dpaftg_ctrl.safety.testing.runner import VerifyReport

__all__ = ["format_markdown", "report_data", "write_report"]


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def report_data(report: VerifyReport) -> dict[str, Any]:
    from dpaftg_ctrl import __version__

    data = asdict(report)
    data["passed"] = report.passed
    data["version"] = __version__
    for prop in data["properties"]:
        prop["margins"] = {k: _finite(v) for k, v in prop["margins"].items()}
    return data


def _fmt(value: float | None, unit: str) -> str:
    if value is None:
        return "-"
    return f"{value + 0.0:+.3g} {unit}"  # (+ 0.0: no "-0")


def format_markdown(report: VerifyReport) -> str:
    verdict = "PASSED: every property holds" if report.passed else "FAILED"
    lines = [f"# Shield verification: cell `{report.cell}`", "",
             f"**{verdict}.** `{report.cell_path}` (sha256 `{report.digest[:16]}`), control {report.control_hz:g} Hz, "
             f"seed {report.seed}, {report.cases} cases per property, {report.elapsed_s:.1f} s.", ""]
    if report.user_limits:
        lines += ["User limits: " + ", ".join(f"`{u}`" for u in report.user_limits), ""]
    lines += ["| property | result | cases | vacuous | time (s) | what it checks |", "|---|---|---|---|---|---|"]
    for p in report.properties:
        result = "n/a" if p.not_applicable else ("holds" if p.passed else "**FAILS**")
        lines.append(f"| `{p.name}` | {result} | {p.cases} | {p.vacuous} | {p.elapsed_s:.1f} | "
                     f"{p.not_applicable or p.summary} |")
    lines += ["", "## Worst margin per limit", "",
              "Smallest margin over all cases (>= 0: held; a property fails below minus its tolerance).", "",
              "| property | limit | worst margin | tolerance |", "|---|---|---|---|"]
    for p in report.properties:
        for limit, margin in sorted(p.margins.items()):
            lines.append(f"| `{p.name}` | `{limit}` | {_fmt(_finite(margin), p.unit)} | {p.tolerance:g} {p.unit} |")
    failures = [p for p in report.properties if p.failure]
    if failures:
        lines += ["", "## Failures", ""]
        for p in failures:
            f = p.failure or {}
            lines += [f"### `{p.name}`: limit `{f['limit']}`, case {f['index']}", "", f"{f['message']}", ""]
            if "counterexample" in f:
                lines += [f"Counterexample: `{f['counterexample']}`; replay with "
                          f"`dpaftg verify-shield --replay {f['counterexample']}`.", ""]
    return "\n".join(lines).rstrip() + "\n"


def write_report(report: VerifyReport, directory: Path) -> tuple[Path, Path]:
    directory.mkdir(parents=True, exist_ok=True)
    js, md = directory / "report.json", directory / "report.md"
    js.write_text(json.dumps(report_data(report), indent=1) + "\n", encoding="utf-8")
    md.write_text(format_markdown(report), encoding="utf-8")
    return js, md
