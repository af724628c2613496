# The paper's robot (config/rv3aj_paper.yaml) measured by a laser tracker instead of a
# ball-bar: a point instrument (docs/measurements.md) reads the ball's (reflector's)
# centre in its own frame, published as geometry_msgs/PointStamped on /instrument/point.
# What `rvcal demo --measure point` runs. No pivot, bar or setups; the tracker's frame
# is estimated (`frame: auto`, six parameters), so J1's offset, a rotation about J1 that
# the frame's rotation takes up, stays at its nominal 0 (not free): the set is
# identifiable and `rvcal calibrate --strict` accepts it.
rvcal_model: 1
name: rv3aj_paper_point
convention: mdh
joints:
  - {name: J1, theta_offset: 0.0, d: 300.0, a: 0.0,   alpha: 0.0,   limits: [-160, 160]}
  - {name: J2, theta_offset: 0.0, d: 0.0,   a: 115.0, alpha: -90.0, limits: [-45, 135]}
  - {name: J3, theta_offset: 0.0, d: 0.0,   a: 100.0, alpha: 0.0,   limits: [0, 135]}
  - {name: J4, theta_offset: 0.0, d: 0.0,   a: 250.0, alpha: 0.0,   limits: [-120, 120]}
  - {name: J5, theta_offset: 0.0, d: 0.0,   a: 0.0,   alpha: -90.0, limits: [-200, 200]}
tool: {x: 0.0, y: 0.0, z: 280.0}
measurement: {type: point, sigma_mm: 0.05, topic: /instrument/point, frame: auto}
free: [J2.theta_offset, J3.theta_offset, J4.theta_offset, J2.a, J3.a, J4.a, tool.z]
noise_deg: 0.01
