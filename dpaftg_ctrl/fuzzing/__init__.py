"""Fuzzers for the codecs that read what arrives from outside: the bus messages, FRI, ATI RDT and CANSimple.

``dpaftg fuzz {bus,fri,rdt,can,all} --cases N --seed S`` (docs/safety.md, "Fuzzing the codecs"). Each target
(:mod:`~dpaftg_ctrl.fuzzing.target`) draws cases from :mod:`~dpaftg_ctrl.fuzzing.mutate` and runs them under
the watchdog of :mod:`~dpaftg_ctrl.fuzzing.runner`; the driver targets live with their drivers
(``dpaftg_ctrl.drivers.*.fuzz``) and are imported by name only when they run.
"""

from dpaftg_ctrl.fuzzing.runner import FuzzReport, TargetReport, replay_case, run_fuzz, run_target
from dpaftg_ctrl.fuzzing.target import TARGETS, Case, FuzzCheckError, FuzzTarget, load_target

__all__ = ["TARGETS", "Case", "FuzzCheckError", "FuzzReport", "FuzzTarget", "TargetReport", "load_target",
           "replay_case", "run_fuzz", "run_target"]
