"""Datasets over recorded episodes: skill windows, slow planner contexts, fast samples; normalisers."""

from dpaftg_ctrl.policies.data.episodes import DatasetSpec, EpisodeArrays, load_episodes, split_episodes
from dpaftg_ctrl.policies.data.normalizer import Normalizer, NormalizerSet, fit_normalizers
from dpaftg_ctrl.policies.data.windows import SlowContexts, WindowSet, build_slow_contexts, build_windows

__all__ = ["DatasetSpec", "EpisodeArrays", "Normalizer", "NormalizerSet", "SlowContexts", "WindowSet",
           "build_slow_contexts", "build_windows", "fit_normalizers", "load_episodes", "split_episodes"]
