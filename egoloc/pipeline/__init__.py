"""One clip through the whole method: `run_clip(clip, cfg) -> LocateResult`, the one function
that `egoloc locate`, the batch and `egoloc evaluate` run per clip (track -> localize ->
assemble -> write: one module per stage, small typed records between them)."""
from .run import run_clip

__all__ = ["run_clip"]
