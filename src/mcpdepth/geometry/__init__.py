"""Projection geometry: pure, typed functions on numpy arrays or torch tensors (any device).

Every projection maps pixel index coordinates to unit rays and back (with a validity mask);
:func:`remap.build_map` / :func:`remap.remap` resample between any two of them.
"""

from .base import Projection
from .cassini import Cassini
from .cubemap import Cubemap
from .cylindrical import Cylindrical
from .erp import ERP
from .fisheye import Equidistant, KannalaBrandt
from .ocam import OCam
from .perspective import Perspective
from .remap import SamplingMap, build_map, remap

__all__ = ["Projection", "ERP", "Cassini", "Cylindrical", "Cubemap", "Perspective", "Equidistant", "KannalaBrandt", "OCam", "SamplingMap", "build_map", "remap"]
