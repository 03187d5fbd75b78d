# Robot model shared by the planner and the simulator (read by the nodes' `robot` parameters).
/**:
  ros__parameters:
    urdf: baxter_left_arm.urdf      # under share/coadapt_ros/urdf, or an absolute path
    table_urdf: table.urdf
    tool_offset: [0.0, 0.0, 0.0]    # tool point in the left_gripper frame (m): finger length
    base_frame: base
