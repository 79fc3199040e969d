"""Localization strategies over one VLM interface: EgoLoc (and EgoLoc-2D), T-PIVOT, Greedy VLM.

Public API: `LocateConfig`, `locate(clip_or_path, out_dir, cfg, client=None) -> LocateResult`
(egoloc.result) and `locate_clip(...)`, the same as the result.json dict.
"""
from .api import locate, locate_clip, resolve_mode
from .trials import lower_median, trial_seed
from .methods import METHODS, SAMPLINGS, Method, Sampling
from .records import EVENTS, AllInteractions, EventResult, Round, TrialResult
from .types import LocateConfig

__all__ = ["LocateConfig", "locate", "locate_clip", "METHODS", "SAMPLINGS", "Method", "Sampling", "EVENTS", "Round",
           "EventResult", "TrialResult", "AllInteractions",
           "lower_median", "resolve_mode", "trial_seed"]
