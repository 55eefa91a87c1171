"""Calibration importers: OCamCalib (with SweepNet-style poses) and OpenCV YAML files -> rig JSON objects."""

from .ocamcalib import read_ocam_file, read_poses_file, rig_from_ocamcalib
from .opencv_yaml import rig_from_opencv_yaml

__all__ = ["read_ocam_file", "read_poses_file", "rig_from_ocamcalib", "rig_from_opencv_yaml"]
