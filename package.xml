<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rvcal_ros</name>
  <version>0.1.0</version>
  <description>Closed-loop kinematic calibration of robot arms with a ball-bar: recorder, calibrator and simulated arm nodes, MCAP session logs, offline calibration, URDF in and calibrated URDF out, several placements and a predicted accuracy.</description>
  <maintainer email="maintainers@rvcal.invalid">rvcal maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- the nodes -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <!-- launch/calibration.launch.py (ros2 launch; not on PyPI, so not in setup.py) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- the core and the CLI -->
  <exec_depend>python3-numpy</exec_depend>
  <!-- scipy: the point instrument's frame fit (frame: auto) -->
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-zstandard</exec_depend>
  <exec_depend>python3-lz4</exec_depend>
  <!-- rvcal import / export: ROS's URDF parser, and lxml to edit the template in place -->
  <exec_depend>urdfdom_py</exec_depend>
  <exec_depend>python3-lxml</exec_depend>
  <!-- pip only (no rosdep key): mcap==1.6.0 (the session log writer), and
       pytransform3d==3.17.0 (the URDF forward kinematics rvcal demo - -robot ur5e and the
       tests check the calibrated URDF with) -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>rosgraph_msgs</test_depend>
  <!-- pip only: rosbags==0.10.11 (an independent reader of the session logs) -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
