"""A fuzz target with planted faults at fixed case indices, for the watchdog's own tests (tests/test_fuzz.py)."""

from __future__ import annotations

import os
import time

from dpaftg_ctrl.fuzzing import Case, FuzzCheckError, FuzzTarget
from dpaftg_ctrl.fuzzing.mutate import Mutator

HANG_IN_C, HANG_IN_PYTHON, STRAY, CHECK, DIES = 3, 4, 5, 7, 8


class PlantedError(ValueError):
    """The planted codec's documented refusal."""


class PlantedTarget(FuzzTarget):
    name = "planted"
    documented = (PlantedError,)
    description = "planted faults: a hang in C, a hang in Python, a stray exception, a failed check, a crash"

    def generate(self, mut: Mutator) -> Case:
        return Case("random", mut.index)

    def run(self, case: Case) -> None:
        index = case.data
        if index == HANG_IN_C:
            time.sleep(3600)
        if index == HANG_IN_PYTHON:
            while True:
                pass
        if index == STRAY:
            raise KeyError("stray")
        if index == CHECK:
            raise FuzzCheckError("accepted something wrong")
        if index == DIES:
            os._exit(3)
        if index % 2:
            raise PlantedError("refused")
