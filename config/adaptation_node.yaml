# adaptation_node: adapts each imitation trajectory to the latest scene, context and weights.
# Load with: adaptation_node --ros-args --params-file config/adaptation_node.yaml
/**:
  ros__parameters:
    time_limit: 5.0           # wall-clock budget of one adaptation (s); over it: failure
    horizon: 11               # MPC prediction horizon T_p (samples)
    mode: mpc                 # "mpc" (receding horizon) or "whole" (one SQP over all T)
    execute: false            # also send verified results to arm/joint_trajectory
    fallback_to_imitation: false  # on failure publish the imitation if it verifies collision-free
    service_timeout: 30.0     # longest adaptation/adapt waits for its result (s)
    context: leaking_bottle   # manipulated object kind until task/context says otherwise
    tool_offset: [0.0, 0.0, 0.0]  # tool point in the left_gripper frame (m)
