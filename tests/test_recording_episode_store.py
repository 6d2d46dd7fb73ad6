from __future__ import annotations

import numpy as np
import pytest

from dpaftg_ctrl.recording import CorruptEpisodeError, EpisodeStore


def _write(store: EpisodeStore, n: int, seed: int = 0, complete: bool = True, background: bool = False):
    rng = np.random.default_rng(seed)
    w = store.create_episode({"shape": "square", "seed": seed, "robot_order": ["a", "b"]}, flush_rows=7,
                             background=background)
    rows = []
    for i in range(n):
        row = {"action": rng.normal(size=14), "phase": i % 5, "ok": bool(i % 2)}
        rows.append(row)
        w.append("control", i / 60, **row)
        if i % 12 == 0:
            w.append("camera/global_left", i / 60, color=rng.integers(0, 255, (8, 10, 3), dtype=np.uint8))
    w.add_event({"kind": "force_abort", "stamp": 1.0, "value": np.float64(3.5)})
    w.close(complete=complete, metrics={"peak": np.float64(12.5), "nan": float("nan")})
    return rows


@pytest.mark.parametrize("background", [False, True])
def test_round_trip_keeps_every_row_and_attr(tmp_path, background):
    store = EpisodeStore(tmp_path / "eps.zarr", mode="w")
    rows = _write(store, 50, background=background)
    again = EpisodeStore(tmp_path / "eps.zarr", mode="r")
    assert again.episodes() == ["episode_000000"]
    ep = again.read("episode_000000")
    ctrl = ep["control"]
    assert ctrl["t"].shape == (50,)
    np.testing.assert_allclose(ctrl["t"], np.arange(50) / 60)
    np.testing.assert_array_equal(ctrl["action"], np.stack([r["action"] for r in rows]))
    np.testing.assert_array_equal(ctrl["phase"], [r["phase"] for r in rows])
    assert ctrl["ok"].dtype == np.bool_
    cam = ep["camera/global_left"]
    assert cam["color"].shape == (5, 8, 10, 3) and cam["color"].dtype == np.uint8
    assert set(ep.streams) == {"control", "camera/global_left"}
    assert ep.attrs["complete"] is True and ep.attrs["shape"] == "square"
    assert ep.attrs["metrics"] == {"peak": 12.5, "nan": None}
    assert ep.attrs["events"][0]["kind"] == "force_abort"


def test_incomplete_episode_is_skipped_and_numbering_continues(tmp_path):
    store = EpisodeStore(tmp_path / "eps.zarr", mode="w")
    _write(store, 10)
    w = store.create_episode({"seed": 1})  # "crash": never closed
    w.append("control", 0.0, action=np.zeros(3))
    _write(store, 5, seed=2)
    assert store.episodes() == ["episode_000000", "episode_000002"]
    assert store.episodes(include_incomplete=True) == ["episode_000000", "episode_000001", "episode_000002"]
    assert len(store) == 2


def test_rows_must_keep_their_fields_and_shapes(tmp_path):
    store = EpisodeStore(tmp_path / "eps.zarr", mode="w")
    w = store.create_episode()
    w.append("control", 0.0, action=np.zeros(3))
    with pytest.raises(ValueError, match="shape"):
        w.append("control", 0.1, action=np.zeros(4))
    with pytest.raises(ValueError, match="fields"):
        w.append("control", 0.1, other=1.0)


def test_read_only_store_refuses_missing_or_foreign_directories(tmp_path):
    with pytest.raises(FileNotFoundError):
        EpisodeStore(tmp_path / "missing.zarr", mode="r")
    import zarr

    zarr.open_group(str(tmp_path / "foreign.zarr"), mode="w").attrs["format"] = "other"
    with pytest.raises(ValueError, match="not a dpaftg episode store"):
        EpisodeStore(tmp_path / "foreign.zarr", mode="r")


def _corrupt(path, how: str) -> None:
    if how == "truncated":
        path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "garbage":
        path.write_bytes(b"\xff\xfe\x00not json")
    else:  # valid JSON, a 'complete' flag that is no boolean
        import json

        meta = json.loads(path.read_text())
        meta["attributes"]["complete"] = "yes"
        path.write_text(json.dumps(meta))


@pytest.mark.parametrize(("where", "how"), [("", "truncated"), ("", "empty"), ("", "flag"),
                                            ("control/action/", "garbage"), ("control/", "truncated")])
def test_one_episode_with_corrupt_metadata_is_skipped_with_a_warning_naming_it(tmp_path, caplog, where, how):
    store = EpisodeStore(tmp_path / "eps.zarr", mode="w")
    for seed in range(3):
        _write(store, 12, seed=seed)
    _corrupt(tmp_path / "eps.zarr" / "episode_000001" / where / "zarr.json", how)
    again = EpisodeStore(tmp_path / "eps.zarr", mode="r")
    with caplog.at_level("WARNING"):
        assert again.episodes() == ["episode_000000", "episode_000002"]
        assert len(again) == 2 and [ep.name for ep in again] == ["episode_000000", "episode_000002"]
    warned = [r.getMessage() for r in caplog.records if "episode_000001" in r.getMessage()]
    assert len(warned) == 1 and "skipped" in warned[0]  # once, naming it
    assert set(again.skipped) == {"episode_000001"} and again.summary()["episodes"] == 2
    with pytest.raises(CorruptEpisodeError, match="episode_000001"):
        again.read("episode_000001")
    np.testing.assert_array_equal(again.read("episode_000002")["control"]["t"], np.arange(12) / 60)
    appended = EpisodeStore(tmp_path / "eps.zarr", mode="a")
    assert appended.create_episode({}).name == "episode_000003"  # the corrupt one's number is not reused
