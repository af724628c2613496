"""
Compensation: the calibration used by a controller that keeps its nominal kinematics.

    solve.py     corrected joints for targets planned with the nominal model (ROS-free)
    targets.py   target files in (YAML, CSV) and the corrected targets out

``rvcal compensate`` (cli/compensate.py) and the ``rvcal_compensator`` node
(nodes/compensator.py) are thin adapters of :func:`compensate`.
"""
from .solve import Compensation, compensate
from ..errors import CompensationError

__all__ = ['Compensation', 'CompensationError', 'compensate']
