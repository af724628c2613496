"""
The error classes for bad input, all of them.

Every problem with what a user hands rvcal (a file, a session, a request, a parameter)
raises a subclass of :class:`RvcalError` with a one-line message that names the
problem. The CLI turns it into ``error: ...`` and exit 2, the nodes into a refused
request. Anything else that escapes is a bug: the CLI prints the traceback and exits 1,
a node logs the traceback and keeps serving. A subclass exists where a caller catches
it on its own (or reads an attribute of it); the module that raises it imports it from
here. Private signals between two functions of one module (not bad input) stay there.

    RvcalError
    +-- ModelError          a model file, a model dict, a result's model
    |   +-- UrdfError           a URDF, a chain, an export request
    |   +-- UrKinematicsError   a result that is not of ur_description's chain
    |   +-- PlanInputError      plan / report arguments
    +-- LayoutError         a parameter name the layout does not have
    +-- TextError           a URDF template's text and its XML disagree
    +-- SessionError        a session path that cannot be read
    +-- CdrError            bytes that are not the CDR message expected
    +-- TableError          a pose table
    +-- SetupError          poses and setups that do not fit the model
    +-- UnsortedStream      samples out of time order
    +-- WindowRefusal       no still window (``wait``: waiting may help)
    +-- InstrumentRefusal   no instrument window (``wait``, ``reason``)
    +-- CaptureRefusal      a capture the recorder cannot make (``wait``)
    +-- MeasurementError    measured values that do not fit the instrument
    +-- CalibrationError    poses that cannot be calibrated
    +-- CompensationError   targets or trajectories that cannot be compensated
    +-- VerifyError         a result or session that cannot be verified
    +-- SimulationError     an unmodelled error this model cannot simulate
    +-- UsageError          command-line arguments (rvcal, demo, live, urdf, replay)
    +-- ParameterError      a node parameter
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
