"""``dpaftg collect --jobs N``: N workers record whole episodes into scratch stores that are copied into the
output in the order one process writes; the streams are those of ``--jobs 1`` (each episode in its own
session), and a killed run's finished episodes are kept by ``--resume``."""

from __future__ import annotations

import numpy as np
import pytest

from dpaftg_ctrl.recording import EpisodeStore
from dpaftg_ctrl.runtime.collect import CollectPlan, collect, record_episode

CELL = "configs/cells/sim_pair.yaml"
# the wall-clock streams (the loop's own timing, each plan's measured compute time) differ from run to run
WALL_CLOCK = {"timing"}


def _plan(**kw):
    return CollectPlan(CELL, ("square", "circle"), 2, seed=7, max_duration=0.3, options={"cameras": False}, **kw)


def _key(store, name):
    a = store.read(name).attrs
    return a["shape"], a["seed"]


def _same_episodes(a: EpisodeStore, b: EpisodeStore) -> None:
    assert a.episodes() == b.episodes()
    for name in a.episodes():
        ea, eb = a.read(name), b.read(name)
        assert ea.attrs == eb.attrs
        assert sorted(ea.streams) == sorted(eb.streams)
        for stream in ea.streams:
            if stream in WALL_CLOCK:
                continue
            for field in ea[stream]:
                if stream == "plan" and field == "latency":
                    continue
                assert np.array_equal(np.asarray(ea[stream][field]), np.asarray(eb[stream][field]),
                                      equal_nan=True), (name, stream, field)


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial") / "d.zarr"
    assert collect(_plan(), out, jobs=1) == (4, 0)
    return EpisodeStore(out, mode="r")


def test_two_workers_write_the_store_one_process_writes(serial, tmp_path):
    seen = []
    out = tmp_path / "d.zarr"
    assert collect(_plan(), out, jobs=2, on_episode=lambda shape, seed, m: seen.append((shape, seed))) == (4, 0)
    assert sorted(seen) == sorted(_plan().draws())
    store = EpisodeStore(out, mode="r")
    assert [_key(store, n) for n in store.episodes()] == [("square", 7), ("square", 8), ("circle", 1007),
                                                          ("circle", 1008)]
    assert "copied_from" not in store.read(store.episodes()[0]).attrs  # the scratch parts leave no trace
    assert not (tmp_path / "d.zarr.parts").exists()
    _same_episodes(serial, store)


def test_resume_keeps_a_killed_runs_finished_episodes_and_their_order(serial, tmp_path):
    out = tmp_path / "d.zarr"
    part = EpisodeStore(tmp_path / "d.zarr.parts" / "part-1.zarr", mode="a")  # what a killed worker left
    record_episode(_plan(), part, "circle", 1007)
    name = part.episodes()[0]
    import zarr

    zarr.open_group(str(part.path / name), mode="a").attrs["marker"] = "from the killed run"
    part.create_episode({"shape": "square", "seed": 8})  # interrupted: incomplete, recorded again
    done = []
    assert collect(_plan(), out, jobs=2, resume=True,
                   on_episode=lambda shape, seed, m: done.append((shape, seed, m is None))) == (3, 1)
    assert ("circle", 1007, True) in done
    store = EpisodeStore(out, mode="r")
    assert [_key(store, n) for n in store.episodes()] == [("square", 7), ("square", 8), ("circle", 1007),
                                                          ("circle", 1008)]  # the one-process order
    assert store.read(store.episodes()[2]).attrs["marker"] == "from the killed run"
    assert not (tmp_path / "d.zarr.parts").exists()


def test_without_resume_a_killed_runs_parts_are_dropped(tmp_path):
    out = tmp_path / "d.zarr"
    part = EpisodeStore(tmp_path / "d.zarr.parts" / "part-1.zarr", mode="a")
    record_episode(_plan(), part, "circle", 1007)
    plan = CollectPlan(CELL, ("square",), 1, seed=7, max_duration=0.3, options={"cameras": False})
    assert collect(plan, out, jobs=2) == (1, 0)
    store = EpisodeStore(out, mode="r")
    assert [_key(store, n) for n in store.episodes()] == [("square", 7)]
    assert not (tmp_path / "d.zarr.parts").exists()


def test_jobs_below_one_is_refused(tmp_path):
    with pytest.raises(ValueError, match="at least 1"):
        collect(_plan(), tmp_path / "d.zarr", jobs=0)
