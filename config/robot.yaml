# Robot model shared by the nodes: give it to any of them after its own file, e.g.
#   sim_node --ros-args --params-file config/sim_node.yaml --params-file config/robot.yaml
# Every key is declared by the nodes named (test/test_node_parameters.py checks that each key
# of each shipped YAML is declared by some node). Positions are in Baxter's `base` frame.
/**:
  ros__parameters:
    arm_urdf: baxter_left_arm.urdf  # sim_node: a name under share/coadapt_ros/urdf, or a path
    table_urdf: table.urdf          # sim_node: the same
    # sim_node, imitation_node, adaptation_node, learning_node: the tool point in the
    # left_gripper frame (m), i.e. the finger length; the planners' kinematics is the
    # shipped Baxter left arm (urdf/baxter_left_arm.urdf)
    tool_offset: [0.0, 0.0, 0.0]
