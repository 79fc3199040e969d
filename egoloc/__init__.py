"""EgoLoc: zero-shot temporal interaction localization (hand-object contact and separation)
in egocentric video with a vision-language model."""
__version__ = "0.1.0"
