# adaptation_node: adapts each imitation trajectory to the latest scene, context and weights.
# Load with: adaptation_node --ros-args --params-file config/adaptation_node.yaml
/**:
  ros__parameters:
    time_limit: 5.0           # wall-clock budget of one adaptation (s); over it: failure
    horizon: 11               # MPC prediction horizon T_p (samples)
    velocity_scale: 1.0       # share of the URDF velocity limits a plan may use (tracking headroom)
    mode: mpc                 # "mpc" (receding horizon) or "whole" (one SQP over all T)
    execute: false            # also send verified results to arm/joint_trajectory
    fallback_to_imitation: false  # on failure publish the imitation if it verifies collision-free
    service_timeout: 30.0     # longest adaptation/adapt waits for its result (s)
    context: leaking_bottle   # manipulated object kind until task/context says otherwise
    tool_offset: [0.0, 0.0, 0.0]  # tool point in the left_gripper frame (m)
    # Motion safety (with execute): what is sent starts where joint_states says the arm is.
    start_tolerance: 0.01     # rad between joint_states and the request's start to count as there
    approach: plan            # start away from the arm: "plan" a verified approach or "refuse"
    approach_margin: 0.01     # extra clearance (m) beyond d_k a planned approach aims for
    approach_speed: 0.3       # mean speed of a planned approach, fraction of the velocity limits
    state_timeout: 0.5        # joint_states older than this (s) do not count: nothing moves
    rest_speed: 0.05          # fastest joint speed (rad/s) of an arm at rest; a moving arm waits
    command_lead: 0.5         # arm command stamped now + this (s): a replayed or late one moves nothing
