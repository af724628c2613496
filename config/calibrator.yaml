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
    # predicted distance error between two ball centres (1 sigma, RMS over the captured
    # poses, mm): the result's verdict and the status judge the calibration by it; the
    # status is not ready until a calibration meets it
    target_accuracy: 0.1
    # frame of /rvcal/markers (read-only; default: the URDF base link, else base_link)
    # base_frame: base_link
    # Instead of model_file, a cell that runs robot_state_publisher can build the model
    # from the latched /robot_description (read-only; model_file must then be ''):
    #   urdf_base: base_link
    #   urdf_tip: tool0
    #   ball: [0.0, 0.0, 120.0]        # ball centre in the tip link frame, mm
    #   pivot: [500.0, -200.0, 80.0]   # fixed ball in the base link frame, mm
    #   bar_length: 400.0              # mm
    #   robot_description_timeout_s: 30.0
