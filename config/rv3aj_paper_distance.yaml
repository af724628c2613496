# The paper's robot (config/rv3aj_paper.yaml) measured by a laser tracer instead of a
# fixed bar: a distance instrument (docs/measurements.md) reads the absolute distance
# from its station to the ball centre, published as sensor_msgs/Range on /instrument/range.
# What `rvcal demo --measure distance` runs. The station sits where the paper's pivot
# does; as for the bar, J1's offset and the station's azimuth cannot be told apart, so
# pivot.y stays at its nominal 0 (not free). An absolute reading: length0 0, held.
rvcal_model: 1
name: rv3aj_paper_distance
convention: mdh
joints:
  - {name: J1, theta_offset: 0.0, d: 300.0, a: 0.0,   alpha: 0.0,   limits: [-160, 160]}
  - {name: J2, theta_offset: 0.0, d: 0.0,   a: 115.0, alpha: -90.0, limits: [-45, 135]}
  - {name: J3, theta_offset: 0.0, d: 0.0,   a: 100.0, alpha: 0.0,   limits: [0, 135]}
  - {name: J4, theta_offset: 0.0, d: 0.0,   a: 250.0, alpha: 0.0,   limits: [-120, 120]}
  - {name: J5, theta_offset: 0.0, d: 0.0,   a: 0.0,   alpha: -90.0, limits: [-200, 200]}
tool: {x: 0.0, y: 0.0, z: 280.0}
measurement: {type: distance, sigma_mm: 0.05, topic: /instrument/range}
pivot: {x: 417.0, y: 0.0, z: 30.0}
free: [J1.theta_offset, J2.theta_offset, J3.theta_offset, J4.theta_offset,
       J2.a, J3.a, J4.a, tool.z, pivot.x, pivot.z]
noise_deg: 0.01
