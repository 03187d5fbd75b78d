# feedback_node: validates feedback/trajectory and kinesthetic captures, resamples them to T.
# Load with: feedback_node --ros-args --params-file config/feedback_node.yaml
/**:
  ros__parameters:
    n_steps: 200              # points T of feedback/accepted (the ProMP's length)
    duration: 10.0            # duration (s) given to feedback whose times are all zero
    limit_tolerance: 0.001    # allowed excess over the joint limits (rad)
    rest_speed: 0.02          # joint speed (rad/s) below which capture ends count as rest
    max_capture_samples: 60000  # most joint_states samples one capture keeps
    max_points: 360000        # most points of a feedback/trajectory (1 h at 100 Hz)
    # A correction must be one a person could give (else rejected with the reason):
    velocity_margin: 1.01     # segment speeds up to this multiple of the velocity limits
    acceleration_limit: 50.0  # largest joint acceleration (rad/s^2) of a correction
    table_tolerance: 0.005    # how far (m) the tool may appear below the table surface
