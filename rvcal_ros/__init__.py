"""rvcal_ros: closed-loop ball-bar kinematic calibration for ROS 2."""
__version__ = "0.1.0"

# the measurement types register what their model files take with the model reader
# (rvcal_ros.model sits below them): importing any part of the package registers them,
# so that a model file of any type reads wherever it is loaded from
from . import measurement  # noqa: E402,F401
