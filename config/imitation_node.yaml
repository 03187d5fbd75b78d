# imitation_node: ProMP learned from demonstrations at start, conditioned on each task/request.
# Load with: imitation_node --ros-args --params-file config/imitation_node.yaml
/**:
  ros__parameters:
    # rosbag2 folders of joint_states, Baxter joint-recorder CSV files, or folders of them;
    # "shipped" = the demonstrations installed with the package (data/demonstrations)
    demonstrations: ["shipped"]
    n_basis: 10               # Gaussian basis functions per joint
    n_steps: 200              # points T of imitation/trajectory and imitation/std
    duration: 10.0            # time_from_start of the last point (s)
    condition_noise: 1.0e-6   # observation noise variance of start and goal (rad^2)
    tool_offset: [0.0, 0.0, 0.0]  # tool point in the left_gripper frame (m)
