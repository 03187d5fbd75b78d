# learning_node: co-active weight updates from feedback/accepted, persisted and republished.
# Load with: learning_node --ros-args --params-file config/learning_node.yaml
/**:
  ros__parameters:
    weights_file: ""          # empty: $ROS_HOME/coadapt_ros/weights.yaml (ROS_HOME: ~/.ros)
    context: leaking_bottle   # manipulated object kind until task/context says otherwise
    rule: checked             # "checked" (re-adapted, never further) or "paper"
    endpoint_tolerance: 0.05  # largest start/goal gap (rad) of a feedback to what it corrects
    tool_offset: [0.0, 0.0, 0.0]  # tool point in the left_gripper frame (m)
    # the checked rule's re-adaptation: the same parameters as adaptation_node
    time_limit: 5.0           # wall-clock budget of one adaptation (s)
    horizon: 11               # MPC prediction horizon T_p (samples)
    velocity_scale: 1.0       # share of the URDF velocity limits a plan may use (tracking headroom)
    mode: mpc                 # "mpc" (receding horizon) or "whole" (one SQP over all T)
