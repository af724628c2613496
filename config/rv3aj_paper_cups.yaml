# The paper's robot (Mitsubishi RV-3AJ, 5 axes, modified DH, paper Table 2) with its real
# ball joints: the pivot cup vertical on the plate, the tool cup along the tool axis, each
# +-25 deg about two perpendicular axes (the paper's figure; twist about the bar free).
#
# The placement is not the paper's. With both cups at +-25 deg, no configuration closes
# the loop at the paper's pivot (417, 0, 30) with the 307.9 mm bar: the tool cup wants the
# wrist above the ball above the pivot, 590 mm over the plate, and the closest the arm
# comes uses 33 deg of the pivot cup (J2 and J3 both at their limits). Here the pivot
# stands 100 mm below the base frame (the robot on a riser) and 200 mm out, where one
# placement reaches a sound pose set (found with `rvcal plan --setups 1`). Even so one
# placement leaves distances between ball positions elsewhere uncertain: see
# rv3aj_paper_cells.yaml (three placements) and `rvcal plan --setups N`.
#
# Joint limits from paper Table 1 (5-axis column): J4 is the wrist pitch, J5 the roll.
# Free set: the paper's 11 parameters. pivot.y is held (its hole on the plate defines the
# base x axis), as `uncertainty` says.
rvcal_model: 1
name: rv3aj_paper_cups
convention: mdh
joints:
  - {name: J1, theta_offset: 0.0, d: 300.0, a: 0.0,   alpha: 0.0,   limits: [-160, 160]}
  - {name: J2, theta_offset: 0.0, d: 0.0,   a: 115.0, alpha: -90.0, limits: [-45, 135]}
  - {name: J3, theta_offset: 0.0, d: 0.0,   a: 100.0, alpha: 0.0,   limits: [0, 135]}
  - {name: J4, theta_offset: 0.0, d: 0.0,   a: 250.0, alpha: 0.0,   limits: [-120, 120]}
  - {name: J5, theta_offset: 0.0, d: 0.0,   a: 0.0,   alpha: -90.0, limits: [-200, 200]}
tool: {x: 0.0, y: 0.0, z: 280.0}
pivot: {x: 200.0, y: 0.0, z: -100.0}
bar_length: 307.9
cups:
  pivot: {axis: [0, 0, 1], limits_deg: [25, 25]}    # base frame: vertical on the plate
  tool: {axis: [0, 0, 1], limits_deg: [25, 25]}     # tool frame: along the tool axis
free: [J1.theta_offset, J2.theta_offset, J3.theta_offset, J4.theta_offset,
       J2.a, J3.a, J4.a, tool.z, pivot.x, pivot.y, pivot.z]
uncertainty: {bar_length: 0.01, pivot.y: 0.05}
noise_deg: 0.01
