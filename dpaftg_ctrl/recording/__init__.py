"""Episode storage (zarr): demonstrations, evaluation rollouts and lab logs."""

from dpaftg_ctrl.recording.episode_store import STREAMS, Episode, EpisodeStore, EpisodeWriter, to_json

__all__ = ["STREAMS", "Episode", "EpisodeStore", "EpisodeWriter", "to_json"]
