# The paper's robot with real ball joints (as rv3aj_paper_cups.yaml: both cups +-25 deg)
# calibrated from three placements of the pivot in one calibration. One robot, shared by
# every setup; a pivot per setup (estimated); one measured bar, held as the scale.
# The placements are the ones `rvcal plan --model config/rv3aj_paper_cups.yaml --setups 3
# --poses 30 --pivot-region 150:550:5,-200:200:3,-300:0:4 --seed 1` chose: predicted
# distance error 0.21 mm (first order, 30 poses each) over everything the plate region
# reaches, where the single placement of rv3aj_paper_cups.yaml with 90 poses gives 0.47.
#
# Sessions: one per setup (`rvcal_recorder` with the parameter setup:=A, ... or
# `rvcal simulate --setup A`), then
#   rvcal calibrate S_A S_B S_C --model config/rv3aj_paper_cells.yaml --setups A,B,C
rvcal_model: 1
name: rv3aj_paper_cells
convention: mdh
joints:
  - {name: J1, theta_offset: 0.0, d: 300.0, a: 0.0,   alpha: 0.0,   limits: [-160, 160]}
  - {name: J2, theta_offset: 0.0, d: 0.0,   a: 115.0, alpha: -90.0, limits: [-45, 135]}
  - {name: J3, theta_offset: 0.0, d: 0.0,   a: 100.0, alpha: 0.0,   limits: [0, 135]}
  - {name: J4, theta_offset: 0.0, d: 0.0,   a: 250.0, alpha: 0.0,   limits: [-120, 120]}
  - {name: J5, theta_offset: 0.0, d: 0.0,   a: 0.0,   alpha: -90.0, limits: [-200, 200]}
tool: {x: 0.0, y: 0.0, z: 280.0}
bars: {main: 307.9}
setups:
  - {name: A, pivot: {x: 550.0, y: 200.0, z: -300.0}, bar: main}
  - {name: B, pivot: {x: 150.0, y: 0.0, z: -100.0}, bar: main}
  - {name: C, pivot: {x: 250.0, y: -200.0, z: -100.0}, bar: main}
cups:
  pivot: {axis: [0, 0, 1], limits_deg: [25, 25]}    # base frame: vertical on the plate
  tool: {axis: [0, 0, 1], limits_deg: [25, 25]}     # tool frame: along the tool axis
free: [J1.theta_offset, J2.theta_offset, J3.theta_offset, J4.theta_offset,
       J2.a, J3.a, J4.a, tool.z,
       A.pivot.x, A.pivot.y, A.pivot.z, B.pivot.x, B.pivot.y, B.pivot.z,
       C.pivot.x, C.pivot.y, C.pivot.z]
uncertainty: {bar.main: 0.01, A.pivot.y: 0.05}
noise_deg: 0.01
