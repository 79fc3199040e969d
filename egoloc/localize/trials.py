"""Combining a strategy's repeated trials: each trial's seed, and the median frame over trials."""
from __future__ import annotations

import numpy as np


def trial_seed(seed: int, trial: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(trial)]).generate_state(1)[0])


def lower_median(values: list[int]) -> int | None:
    v = sorted(int(x) for x in values if x is not None)
    return v[(len(v) - 1) // 2] if v else None
