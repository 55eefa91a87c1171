"""Synthetic 360° rigs: procedural scenes, a vectorized ray caster, ground truth and dataset writers.

``make_scene`` builds a seeded indoor/outdoor scene in the rig frame, ``builtin_rig`` the Deep360-like
square, 3D60-like triangle and top-bottom rigs, ``render_camera`` / ``render_rig`` color and range
images, ``pair_ground_truth`` / ``render_pair`` / ``render_perspective_pair`` rectified pairs with
disparity and occlusion masks, and ``write_native`` / ``write_deep360`` / ``write_3d60`` the layouts.
"""

from .ground_truth import pair_ground_truth, render_pair
from .perspective import render_perspective_pair
from .primitives import Box, Cylinder, Plane, Sphere
from .raycast import Hit, cast
from .render import render_camera, render_range, render_rig
from .rigs import BUILTIN_RIGS, builtin_rig
from .scene import Scene, make_scene, sky_mask
from .textures import Material
from .writers import write_3d60, write_deep360, write_native, write_split

__all__ = ["make_scene", "Scene", "sky_mask", "Material", "Box", "Cylinder", "Plane", "Sphere", "Hit", "cast",
           "builtin_rig", "BUILTIN_RIGS", "render_camera", "render_range", "render_rig", "pair_ground_truth",
           "render_pair", "render_perspective_pair", "write_native", "write_deep360", "write_3d60", "write_split"]
