"""Hand motion: 3D lifting, ego-motion registration, speed; the 2D variant. The output is a Track."""
from .pipeline import StageTimes, compute_track
from .track import Track

__all__ = ["Track", "compute_track", "StageTimes"]
