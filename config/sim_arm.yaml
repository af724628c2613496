# Parameters of the simulated arm (/rvcal/sim_arm). Use with
#   rvcal_sim_arm --ros-args --params-file config/sim_arm.yaml
# All read-only: the session is planned at start.
/rvcal/sim_arm:
  ros__parameters:
    model_file: config/rv3aj_paper.yaml   # the nominal model; the true robot differs
    rate_hz: 250.0                        # JointState rate on /joint_states (up to 5000)
    n_poses: 50                           # still holds per session
    seed: 0                               # true robot and path
    hold_s: 2.0                           # seconds of each hold
    speed_deg_s: 60.0                     # joint speed of the moves
    truth_out: ''                         # write the true model YAML here ('' = no)
    loop: true                            # start over at the end
