# Parameters of the recorder node (/rvcal/recorder). Use with
#   rvcal_recorder --ros-args --params-file config/recorder.yaml
/rvcal/recorder:
  ros__parameters:
    model_file: config/rv3aj_paper.yaml   # relative to the working directory
    log_dir: sessions                     # one bag folder per session in here
    still_window_s: 0.5                   # the arm must be still this long to capture
    still_tolerance_deg: 0.1              # max peak-to-peak of every joint in the window
    still_timeout_s: 0.0                  # wait this long for the arm to settle (0: refuse)
    stale_s: 0.5                          # refuse when the newest JointState is older
    ring_s: 10.0                          # seconds of samples kept in memory
