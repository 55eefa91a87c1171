"""mcpdepth: metric omnidirectional depth from multiple calibrated 360° cameras.

The package follows the method of MCPDepth (CVPR 2026): every camera pair is
reprojected into cylindrical panoramas around its baseline (``geometry``,
``pairs``), matched (``stereo`` network or the classical ``matching.sgbm``),
turned into range and aligned with the reference camera (``fusion.splat``),
and fused (``fusion``); ``pipeline`` and ``cli`` tie the stages together.
"""

__version__ = "0.1.0"
