"""rvcal_ros: closed-loop ball-bar kinematic calibration for ROS 2."""
__version__ = "0.1.0"
