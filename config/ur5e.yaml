# The example UR-class arm (config/ur5e.urdf), as `rvcal import` writes it:
#   rvcal import config/ur5e.urdf --base base_link --tip tool0 --ball 0,0,120 \
#                --pivot 500,-200,80 --bar 400 --out config/ur5e.yaml
# (urdf.source made relative: it is read relative to this file). free: auto frees every
# origin and offset on the chain, the tool and the pivot; identifiability holds what a
# distance cannot see (about two thirds of it for a 6-axis arm).
rvcal_model: 1
name: ur5e
convention: urdf
urdf: {source: ur5e.urdf, base: base_link, tip: tool0}
joints:
- name: base_link-base_link_inertia
  type: fixed
  xyz: [0.0, 0.0, 0.0]
  rpy: [0.0, 0.0, 180.0]
- name: shoulder_pan_joint
  type: revolute
  xyz: [0.0, 0.0, 162.5]
  rpy: [0.0, 0.0, 0.0]
  axis: [0.0, 0.0, 1.0]
  theta_offset: 0.0
  limits: [-360.0, 360.0]
- name: shoulder_lift_joint
  type: revolute
  xyz: [0.0, 0.0, 0.0]
  rpy: [90.0, 0.0, 0.0]
  axis: [0.0, 0.0, 1.0]
  theta_offset: 0.0
  limits: [-360.0, 360.0]
- name: elbow_joint
  type: revolute
  xyz: [-425.0, 0.0, 0.0]
  rpy: [0.0, 0.0, 0.0]
  axis: [0.0, 0.0, 1.0]
  theta_offset: 0.0
  limits: [-180.0, 180.0]
- name: wrist_1_joint
  type: revolute
  xyz: [-392.2, 0.0, 133.3]
  rpy: [0.0, 0.0, 0.0]
  axis: [0.0, 0.0, 1.0]
  theta_offset: 0.0
  limits: [-360.0, 360.0]
- name: wrist_2_joint
  type: revolute
  xyz: [0.0, -99.7, 0.0]
  rpy: [90.0, 0.0, 0.0]
  axis: [0.0, 0.0, 1.0]
  theta_offset: 0.0
  limits: [-360.0, 360.0]
- name: wrist_3_joint
  type: revolute
  xyz: [0.0, 99.6, 0.0]
  rpy: [90.0, 180.0, 180.0]
  axis: [0.0, 0.0, 1.0]
  theta_offset: 0.0
  limits: [-360.0, 360.0]
- name: wrist_3-flange
  type: fixed
  xyz: [0.0, 0.0, 0.0]
  rpy: [0.0, -90.0, -90.0]
- name: flange-tool0
  type: fixed
  xyz: [0.0, 0.0, 0.0]
  rpy: [90.0, 0.0, 90.0]
tool: {x: 0.0, y: 0.0, z: 120.0}
pivot: {x: 500.0, y: -200.0, z: 80.0}
bar_length: 400.0
free: auto
noise_deg: 0.01
uncertainty: {bar_length: 0.01}
