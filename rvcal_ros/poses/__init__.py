"""
Poses: what a calibration is computed from, and where they come from.

    extract.py   still stretches of a joint-state stream averaged into poses (the same
                 stillness test the recorder applies at capture)
    window.py    the recorder's still window: stamps fit to time it, no gap, the motion
                 test (what a live capture is judged and averaged over)
    session.py   the poses of a recorded session for a model: captured, or extracted
    setups.py    several sessions and placements: the setup of every pose
    measured.py  what a distance / point instrument measured at each pose of a session
                 (captured measurements paired by stamp, or its stream averaged)
    table.py     pose tables: a session as a CSV file, in and out
"""
from .extract import ExtractedPoses, StillExtractor, StillParams, extract_poses, window_motion

__all__ = ['ExtractedPoses', 'StillExtractor', 'StillParams', 'extract_poses', 'window_motion']
