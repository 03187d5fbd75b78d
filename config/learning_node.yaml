# learning_node: co-active weight updates from feedback/accepted, persisted and republished.
# Load with: learning_node --ros-args --params-file config/learning_node.yaml
/**:
  ros__parameters:
    weights_file: ""          # empty: $ROS_HOME/coadapt_ros/weights.yaml (ROS_HOME: ~/.ros)
    context: leaking_bottle   # manipulated object kind until task/context says otherwise
    rule: checked             # "checked" (re-adapted, never further), "paper" or "normalized"
    endpoint_tolerance: 0.05  # largest start/goal gap (rad) of a feedback to what it corrects
    tool_offset: [0.0, 0.0, 0.0]  # tool point in the left_gripper frame (m)
    # the checked rule's re-adaptation: the same parameters as adaptation_node
    time_limit: 5.0           # wall-clock budget of one adaptation (s)
    horizon: 11               # MPC prediction horizon T_p (samples)
    velocity_scale: 1.0       # share of the URDF velocity limits a plan may use (tracking headroom)
    mode: mpc                 # "mpc" (receding horizon) or "whole" (one SQP over all T)
    # the moved-end checks' imitation: the same parameters as imitation_node
    demonstrations: ["shipped"]  # rosbag2 folders, Baxter CSV files or folders; "shipped" = ours
    n_basis: 10               # Gaussian basis functions per joint
    n_steps: 200              # points T of the imitation
    condition_noise: 1.0e-6   # observation noise variance of start and goal (rad^2)
