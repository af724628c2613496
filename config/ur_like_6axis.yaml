# A 6-axis arm in standard DH (UR5e-like geometry). The ball sits off the flange axis
# (tool.x) so that the joint-6 offset is visible; joint-6 d and tool.z lie on one axis,
# so only tool.z is free.
rvcal_model: 1
name: ur_like_6axis
convention: dh
joints:
  - {name: shoulder_pan_joint,  theta_offset: 0.0, d: 162.5, a: 0.0,    alpha: 90.0,  limits: [-180, 180]}
  - {name: shoulder_lift_joint, theta_offset: 0.0, d: 0.0,   a: -425.0, alpha: 0.0,   limits: [-180, 0]}
  - {name: elbow_joint,         theta_offset: 0.0, d: 0.0,   a: -392.2, alpha: 0.0,   limits: [-160, 160]}
  - {name: wrist_1_joint,       theta_offset: 0.0, d: 133.3, a: 0.0,    alpha: 90.0,  limits: [-180, 180]}
  - {name: wrist_2_joint,       theta_offset: 0.0, d: 99.7,  a: 0.0,    alpha: -90.0, limits: [-180, 180]}
  - {name: wrist_3_joint,       theta_offset: 0.0, d: 99.6,  a: 0.0,    alpha: 0.0,   limits: [-180, 180]}
tool: {x: 40.0, y: 0.0, z: 60.0}
pivot: {x: 450.0, y: 100.0, z: 0.0}
bar_length: 350.0
free: [shoulder_lift_joint.theta_offset, elbow_joint.theta_offset,
       wrist_1_joint.theta_offset, wrist_2_joint.theta_offset, wrist_3_joint.theta_offset,
       shoulder_lift_joint.a, elbow_joint.a, wrist_1_joint.d, wrist_2_joint.d,
       tool.x, tool.z, pivot.x, pivot.y, pivot.z]
uncertainty: {bar_length: 0.01}
noise_deg: 0.01
