"""
The error classes for bad input, all of them.

More in docs/modules.md, ``rvcal_ros/errors.py``.
"""
from __future__ import annotations


class RvcalError(Exception):
    """Bad input; the message is one line for the user."""


class ModelError(RvcalError):
    """A model file or model dictionary that cannot be used; the message names the key."""


class UrdfError(ModelError):
    """A URDF, a chain or an export request that cannot be used (one line)."""


class UrKinematicsError(ModelError):
    """A result that is not a calibration of ur_description's chain (names the joint)."""


class PlanInputError(ModelError):
    """Bad command-line input for plan / report (exit 2)."""


class LayoutError(RvcalError):
    """A parameter name the layout does not have (the message names it)."""


class TextError(RvcalError):
    """The template's text and its parsed XML disagree (one line)."""


class SessionError(RvcalError):
    """A session path that cannot be read; the message is one line for the user."""


class CdrError(RvcalError):
    """Bytes that are not a valid CDR message of the expected type."""


class TableError(RvcalError):
    """A pose table that cannot be read for the model (the message says where)."""


class SetupError(RvcalError):
    """Poses and setups that do not fit the model (the message says which)."""


class UnsortedStream(RvcalError):
    """Samples fed out of time order (the caller falls back to the whole-array path)."""


class WindowRefusal(RvcalError):
    """No still window; ``wait``: waiting may help (the arm moving, data coming in)."""

    def __init__(self, message: str, wait: bool = False):
        super().__init__(message)
        self.wait = wait


class InstrumentRefusal(RvcalError):
    """No usable instrument window; ``wait``: waiting may help (data coming in)."""

    def __init__(self, message: str, wait: bool = False, reason: str = ''):
        super().__init__(message)
        self.wait = wait
        self.reason = reason      # missing | stale | stamps | gap | few | moved


class CaptureRefusal(RvcalError):
    """A capture that cannot be made; ``wait`` when waiting may help (arm moving)."""

    def __init__(self, message: str, wait: bool = False):
        super().__init__(message)
        self.wait = wait


class MeasurementError(RvcalError):
    """Measured values that do not fit the model's instrument (the message says why)."""


class CalibrationError(RvcalError):
    """The poses cannot be calibrated (too few, nothing identifiable, bad values)."""


class CompensationError(RvcalError):
    """Targets or a trajectory that cannot be compensated, or models that do not fit."""


class VerifyError(RvcalError):
    """A result or a session that cannot be verified (the message says why)."""


class SimulationError(RvcalError):
    """An unmodelled error that cannot be simulated on this model (the message says why)."""


class UsageError(RvcalError):
    """Command-line arguments that cannot be used (one line, exit 2)."""


class ParameterError(RvcalError):
    """A node parameter that cannot be used (the message names it)."""
