"""Counts-to-SI conversion of an ATI sensor, from its configuration XML (netftapi2.xml) or YAML overrides.

The sensor publishes its active configuration at ``http://<sensor>/netftapi2.xml``: ``cfgcpf`` and ``cfgcpt``
are the counts per force and per torque unit, ``scfgfu`` and ``scfgtu`` name those units (N, lbf, kN, ...;
N-m, N-mm, lbf-in, ...). An RDT count divided by counts-per-unit gives the value in the configured unit; this
module folds the unit into the factor so that the driver always yields newtons and newton-metres.
"""

from __future__ import annotations

import urllib.request
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Calibration", "CalibrationError", "load_calibration", "parse_calibration_xml"]

FORCE_UNITS_N = {"n": 1.0, "kn": 1000.0, "lbf": 4.4482216152605, "klbf": 4448.2216152605, "kgf": 9.80665,
                 "gf": 0.00980665}
TORQUE_UNITS_NM = {"n-m": 1.0, "nm": 1.0, "n-mm": 1e-3, "nmm": 1e-3, "kn-m": 1000.0, "lbf-in": 0.112984829,
                   "lbf-ft": 1.3558179483, "kgf-cm": 0.0980665, "gf-cm": 9.80665e-5, "kgf-m": 9.80665}


class CalibrationError(ValueError):
    """The calibration could not be read or makes no sense (missing field, non-positive counts, unknown unit)."""


@dataclass(frozen=True)
class Calibration:
    """``counts_per_newton`` and ``counts_per_newton_metre``: divide RDT counts by these for SI values."""

    counts_per_newton: float
    counts_per_newton_metre: float
    source: str = ""

    def __post_init__(self) -> None:
        for key in ("counts_per_newton", "counts_per_newton_metre"):
            val = getattr(self, key)
            if not (val > 0 and val < float("inf")):
                raise CalibrationError(f"calibration {key} must be positive and finite, got {val}")

    def to_si(self, counts: tuple[int, ...] | list[int]) -> list[float]:
        f, t = self.counts_per_newton, self.counts_per_newton_metre
        return [counts[0] / f, counts[1] / f, counts[2] / f, counts[3] / t, counts[4] / t, counts[5] / t]

    def to_counts(self, wrench: list[float] | tuple[float, ...]) -> list[int]:
        f, t = self.counts_per_newton, self.counts_per_newton_metre
        return [round(wrench[i] * (f if i < 3 else t)) for i in range(6)]


def _field(root: ET.Element, tag: str) -> str | None:
    for elem in root.iter():
        if elem.tag.rsplit("}", 1)[-1].lower() == tag and elem.text is not None:
            return elem.text.strip()
    return None


def parse_calibration_xml(text: str | bytes, source: str = "<xml>") -> Calibration:
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise CalibrationError(f"{source}: not valid XML: {exc}") from None
    values = {}
    for tag in ("cfgcpf", "cfgcpt"):
        raw = _field(root, tag)
        if raw is None:
            raise CalibrationError(f"{source}: no <{tag}> element")
        try:
            values[tag] = float(raw)
        except ValueError:
            raise CalibrationError(f"{source}: <{tag}> is not a number: {raw!r}") from None
    fu = (_field(root, "scfgfu") or "N").lower()
    tu = (_field(root, "scfgtu") or "N-m").lower()
    if fu not in FORCE_UNITS_N:
        raise CalibrationError(f"{source}: unknown force unit {fu!r} (known: {sorted(FORCE_UNITS_N)})")
    if tu not in TORQUE_UNITS_NM:
        raise CalibrationError(f"{source}: unknown torque unit {tu!r} (known: {sorted(TORQUE_UNITS_NM)})")
    # value_in_unit = counts / cpf; newtons = value_in_unit * N_per_unit  ->  counts per newton = cpf / N_per_unit
    return Calibration(values["cfgcpf"] / FORCE_UNITS_N[fu], values["cfgcpt"] / TORQUE_UNITS_NM[tu], source)


def load_calibration(xml: str | None, host: str, counts_per_force: float | None = None,
                     counts_per_torque: float | None = None, timeout: float = 2.0) -> Calibration:
    """YAML overrides win; otherwise read ``xml`` (a file path or an http URL), by default the sensor's page.

    Overrides are counts per newton and per newton-metre. With both given, nothing is read.
    """
    if counts_per_force is not None and counts_per_torque is not None:
        return Calibration(counts_per_force, counts_per_torque, "config override")
    source = xml or f"http://{host}/netftapi2.xml"
    try:
        if source.startswith(("http://", "https://")):
            with urllib.request.urlopen(source, timeout=timeout) as response:
                text = response.read()
        else:
            text = Path(source).read_bytes()
    except OSError as exc:
        raise CalibrationError(f"cannot read the calibration from {source}: {exc}; set calibration_xml to a "
                               f"saved netftapi2.xml or counts_per_force/counts_per_torque in the cell") from None
    cal = parse_calibration_xml(text, source)
    return Calibration(counts_per_force or cal.counts_per_newton, counts_per_torque or cal.counts_per_newton_metre,
                       source)
