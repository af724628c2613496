"""
Poses: what a calibration is computed from, and where they come from.

More in docs/modules.md, ``rvcal_ros/poses/__init__.py``.
"""
from .extract import ExtractedPoses, StillExtractor, StillParams, extract_poses, window_motion

__all__ = ['ExtractedPoses', 'StillExtractor', 'StillParams', 'extract_poses', 'window_motion']
