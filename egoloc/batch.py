"""The batch API under the name it was first published as (`from egoloc.batch import
ray_mapper`): every name is egoloc.runner's, which holds the code."""
from .runner import *  # noqa: F401,F403
from .runner import __all__  # noqa: F401
