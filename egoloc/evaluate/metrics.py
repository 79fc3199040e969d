"""The paper's temporal-interaction-localization metrics (EgoLoc, Section IV-C; docs/formats.md).

Per video, from an estimate (T_c', T_s') -- either may be missing -- and the truth (T_c, T_s):

- **SR@gamma** (Success Rate): "the proportion of successfully matched contact/separation
  timestamps ... One estimation can be regarded as a success if the frame interval between the
  estimated and ground-truth timestamps falls within the preset tolerance range" -- here
  |est - gt| <= gamma frames. Both estimates of a video count, so a video scores 0, 0.5 or 1 and
  the mean over videos equals the pooled proportion over all timestamps. A missing estimate is a
  failure.
- **MAE** (Mean Absolute Error): "the frame interval between the estimated and ground-truth
  timestamps for each video", the mean over the video's two estimates. A missing estimate enters
  as an error of `num_frames` frames (one more than the largest error any real estimate can
  have), so leaving an event out is never better than guessing; how many were missing is
  reported separately (`missing`). MAE in seconds is the frame MAE / fps.
- **MoF** (Mean over Frames): "the percentage of the frames with correctly estimated stages
  (pre-contact, in-contact, or post-contact) out of the total frames for each video".
- **IoU**: "the overlap between the estimated and ground-truth segments of the in-contact stage
  ... the ratio of the intersection to the union of the two frame sets".

Stage convention (the same for truth and estimate): frame f is *pre-contact* if f < T_c,
*in-contact* if T_c <= f < T_s, *post-contact* otherwise -- the contact frame is the first frame
in contact, the separation frame the first frame apart. Consequences for odd estimates:
separation at or before contact gives an empty in-contact set (frames before T_c' pre, the rest
post); a missing contact means no contact at all (every frame pre-contact); a missing separation
means the contact lasts to the end of the clip (no post-contact frames).

Aggregation: each metric averaged over videos within a trial, then mean and (population,
ddof=0) standard deviation over the K trials, as the paper reports "the averaged evaluation
metrics across the 5 trials" and their standard deviations (Table IV).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np

GAMMAS: tuple[int, ...] = (1, 2, 3)
PRE, IN, POST = 0, 1, 2


@dataclass(frozen=True)
class VideoScore:
    """The metrics of one estimate on one video."""

    sr: dict[int, float]            # gamma -> 0, 0.5 or 1 (both events)
    sr_contact: dict[int, float]    # gamma -> 0 or 1
    sr_separation: dict[int, float]
    mae: float                      # frames, mean over the two estimates (missing = num_frames)
    mae_s: float                    # seconds
    mof: float
    iou: float
    err_contact: int | None         # signed est - gt, None when missing
    err_separation: int | None
    missing: int                    # how many of the two estimates are missing (0..2)

    def flat(self) -> dict[str, float]:
        """Metric name -> value, the keys used in metrics.json."""
        out: dict[str, float] = {}
        for g in sorted(self.sr):
            out[f"SR@{g}"] = self.sr[g]
        for g in sorted(self.sr_contact):
            out[f"SRc@{g}"] = self.sr_contact[g]
            out[f"SRs@{g}"] = self.sr_separation[g]
        out.update({"MAE": self.mae, "MAE_s": self.mae_s, "MoF": self.mof, "IoU": self.iou,
                    "missing": float(self.missing)})
        return out


def _check_truth(gt_contact: int, gt_separation: int, num_frames: int) -> None:
    if num_frames <= 0:
        raise ValueError(f"num_frames must be positive (got {num_frames})")
    if not 0 <= gt_contact < gt_separation < num_frames:
        raise ValueError(f"truth must satisfy 0 <= contact < separation < num_frames "
                         f"(got {gt_contact}, {gt_separation}, {num_frames})")


def stages(contact: int | None, separation: int | None, num_frames: int) -> np.ndarray:
    """Stage label (PRE, IN, POST) of every frame 0..num_frames-1 under the module's convention."""
    f = np.arange(num_frames)
    if contact is None:
        return np.full(num_frames, PRE, dtype=np.int8)
    sep = num_frames if separation is None else separation
    lab = np.where(f < contact, PRE, np.where(f < sep, IN, POST))
    return lab.astype(np.int8)


def in_contact_set(contact: int | None, separation: int | None, num_frames: int) -> np.ndarray:
    """Boolean mask of the in-contact frames [T_c, T_s) within the clip (empty if T_s <= T_c)."""
    return stages(contact, separation, num_frames) == IN


def success(est: int | None, gt: int, gamma: int) -> bool:
    """One estimate is a success when it exists and |est - gt| <= gamma frames (Section IV-C)."""
    return est is not None and abs(int(est) - int(gt)) <= gamma


def abs_error(est: int | None, gt: int, num_frames: int) -> int:
    """|est - gt| in frames; a missing estimate costs num_frames (see the module docstring)."""
    return num_frames if est is None else abs(int(est) - int(gt))


def mof(est_contact: int | None, est_separation: int | None, gt_contact: int, gt_separation: int,
        num_frames: int) -> float:
    """Mean over Frames: the fraction of frames whose stage is estimated correctly."""
    a = stages(est_contact, est_separation, num_frames)
    b = stages(gt_contact, gt_separation, num_frames)
    return float(np.mean(a == b))


def iou(est_contact: int | None, est_separation: int | None, gt_contact: int, gt_separation: int,
        num_frames: int) -> float:
    """IoU of the estimated and true in-contact frame sets (the truth's set is never empty)."""
    a = in_contact_set(est_contact, est_separation, num_frames)
    b = in_contact_set(gt_contact, gt_separation, num_frames)
    union = int(np.sum(a | b))
    return float(np.sum(a & b)) / union if union else 1.0


def score_video(est_contact: int | None, est_separation: int | None, gt_contact: int, gt_separation: int,
                num_frames: int, fps: float, gammas: Sequence[int] = GAMMAS) -> VideoScore:
    """All metrics of one estimate on one video."""
    _check_truth(gt_contact, gt_separation, num_frames)
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"fps must be positive (got {fps})")
    sc = {g: float(success(est_contact, gt_contact, g)) for g in gammas}
    ss = {g: float(success(est_separation, gt_separation, g)) for g in gammas}
    mae = (abs_error(est_contact, gt_contact, num_frames) + abs_error(est_separation, gt_separation, num_frames)) / 2
    return VideoScore(
        sr={g: (sc[g] + ss[g]) / 2 for g in gammas}, sr_contact=sc, sr_separation=ss,
        mae=float(mae), mae_s=float(mae) / fps,
        mof=mof(est_contact, est_separation, gt_contact, gt_separation, num_frames),
        iou=iou(est_contact, est_separation, gt_contact, gt_separation, num_frames),
        err_contact=None if est_contact is None else int(est_contact) - gt_contact,
        err_separation=None if est_separation is None else int(est_separation) - gt_separation,
        missing=int(est_contact is None) + int(est_separation is None))


def mean_over_videos(scores: Iterable[Mapping[str, float]]) -> dict[str, float]:
    """One trial: each metric averaged over the videos (the paper's 'average ... across all videos')."""
    rows = list(scores)
    if not rows:
        return {}
    keys = rows[0].keys()
    return {k: float(np.mean([r[k] for r in rows])) for k in keys}


@dataclass(frozen=True)
class MeanStd:
    mean: float
    std: float

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def mean_std_over_trials(per_trial: Sequence[Mapping[str, float]]) -> dict[str, MeanStd]:
    """Mean and population std (ddof=0) of each metric over the trials; NaN trials are skipped."""
    if not per_trial:
        return {}
    out: dict[str, MeanStd] = {}
    for k in per_trial[0].keys():
        v = np.array([t[k] for t in per_trial if t.get(k) is not None], dtype=float)
        v = v[np.isfinite(v)]
        out[k] = MeanStd(float(v.mean()), float(v.std())) if v.size else MeanStd(float("nan"), float("nan"))
    return out


def grid_hit(frames: Iterable[int], truth: int, gamma: int) -> bool:
    """Grid recall of one grid: does it show a frame within gamma frames of the truth?"""
    from .grids import grid_distance

    frames = list(frames)
    return bool(frames) and grid_distance(frames, truth) <= gamma
