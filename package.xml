<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rvcal_ros</name>
  <version>0.1.0</version>
  <description>Closed-loop kinematic calibration of robot arms with a ball-bar: recorder, calibrator and simulated arm nodes, MCAP session logs, offline calibration.</description>
  <maintainer email="maintainers@rvcal.invalid">rvcal maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- rvcal import / export: ROS's URDF parser, and lxml to edit the template in place -->
  <exec_depend>urdfdom_py</exec_depend>
  <exec_depend>python3-lxml</exec_depend>
  <!-- pip: pytransform3d==3.17.0, the URDF forward kinematics that rvcal demo - -robot
       ur5e and the tests check the calibrated URDF with (no rosdep key) -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-lxml</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
