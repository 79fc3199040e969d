"""Localization strategies over one VLM interface: EgoLoc (and EgoLoc-2D), T-PIVOT, Greedy VLM.

Public API: `LocateConfig`, `locate_clip(clip_or_path, out_dir, cfg, client=None) -> dict`.
"""
from .api import locate_clip, lower_median, resolve_mode, trial_seed
from .methods import METHODS, SAMPLINGS, Method, Sampling
from .types import EVENTS, EventResult, LocateConfig, Round, TrialResult

__all__ = ["LocateConfig", "locate_clip", "METHODS", "SAMPLINGS", "Method", "Sampling", "EVENTS", "Round", "EventResult", "TrialResult",
           "lower_median", "resolve_mode", "trial_seed"]
