# Parameters of the calibrator node (/rvcal/calibrator):
#   rvcal_calibrator --ros-args --params-file config/calibrator.yaml
# Paths are relative to the working directory of the node.
/rvcal/calibrator:
  ros__parameters:
    # robot model (mm, deg); its `free` list is what gets calibrated
    model_file: config/rv3aj_paper.yaml
    # result files <YYYYmmdd-HHMMSS>_<robot>_result.yaml are written here
    log_dir: sessions
    # status shows ready once every predicted 1-sigma (Cramer-Rao, deg or mm) is below
    # its target: one number for every free parameter, or a YAML map as a string, e.g.
    #   target_std: "{default: 0.05, J2.a: 0.02, tool.z: 0.02}"
    target_std: 0.05
    # poses before the std is predicted; 0 = number of identifiable parameters + 1
    min_poses: 0
