"""The in-contact segment (contact..separation) as an mp4, for looking at what was found."""
from __future__ import annotations

from pathlib import Path


def write_segment_mp4(clip, start: int | None, stop: int | None, path: str | Path, pad: int = 0) -> Path | None:
    """Write frames start..stop (inclusive, widened by `pad`) with cv2's mp4v codec at the clip's
    frame rate. Returns None (and writes nothing) when the segment is unknown or empty. The file is
    rendered beside its destination and renamed into place, so a kill never leaves half a video."""
    import cv2

    from ..cache import atomic_path

    if start is None or stop is None or stop < start:
        return None
    path = Path(path)
    lo, hi = max(0, int(start) - pad), min(clip.num_frames - 1, int(stop) + pad)
    with atomic_path(path, suffix=".mp4") as tmp:   # the suffix tells OpenCV the container
        w = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(clip.fps), (clip.width, clip.height))
        try:
            if not w.isOpened():
                raise RuntimeError("cv2.VideoWriter could not open an mp4v writer")
            for _, rgb in clip.iter_frames(lo, hi + 1):
                w.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        finally:
            w.release()
    return path
