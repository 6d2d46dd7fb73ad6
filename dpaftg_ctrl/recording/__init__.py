"""Episode storage (zarr): demonstrations, evaluation rollouts and lab logs."""

from dpaftg_ctrl.recording.episode_store import (
    STREAMS,
    CorruptEpisodeError,
    Episode,
    EpisodeStore,
    EpisodeWriter,
    to_json,
)

__all__ = ["STREAMS", "CorruptEpisodeError", "Episode", "EpisodeStore", "EpisodeWriter", "to_json"]
