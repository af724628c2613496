"""
Poses: what a calibration is computed from, and where they come from.

More in docs/modules.md, ``rvcal_ros/poses/__init__.py``.
"""
