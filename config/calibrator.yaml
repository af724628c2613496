# Parameters of the calibrator node (/rvcal/calibrator):
#   rvcal_calibrator --ros-args --params-file config/calibrator.yaml
# Paths are relative to the working directory of the node. model_file and log_dir are
# read once at start (read-only); the others can be changed at run time.
/rvcal/calibrator:
  ros__parameters:
    # robot model (mm, deg); its `free` list is what gets calibrated
    model_file: config/rv3aj_paper.yaml
    # result files <YYYYmmdd-HHMMSS>_<robot>_result.yaml are written here
    log_dir: sessions
    # status shows ready once every predicted 1-sigma (Cramer-Rao, deg or mm) is below
    # its target: target_std for every free parameter without a target of its own ...
    target_std: 0.05
    # ... and one double per parameter where it differs (0: target_std), e.g.
    #   target_std.J2.a: 0.02
    #   target_std.tool.z: 0.02
    # (on the command line: -p target_std.J2.a:=0.02). A YAML map in a string,
    # target_std: "{default: 0.05, J2.a: 0.02}", still works but is deprecated.
    # poses before the std is predicted; 0 = number of identifiable parameters + 1
    min_poses: 0
