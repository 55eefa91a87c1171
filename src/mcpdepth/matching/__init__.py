"""Stage-1 matchers: the :class:`Matcher` protocol and the training-free SGBM backend."""

from .base import Matcher, disparity_search_range
from .sgbm import SGBMConfig, SGBMMatcher

__all__ = ["Matcher", "SGBMConfig", "SGBMMatcher", "disparity_search_range"]
