# sim_node: PyBullet stand-in for Baxter's left arm. Every parameter with its default.
# sim_node --ros-args --params-file config/sim_node.yaml
/**:
  ros__parameters:
    gui: false                      # open a PyBullet window (default headless DIRECT)
    publish_rate: 100.0             # joint_states and control rate (Hz, wall clock)
    real_time_factor: 1.0           # simulated seconds per wall-clock second
    physics_rate: 400.0             # physics steps per simulated second
    position_gain: 0.3              # PyBullet position-control gain
    force_scale: 100.0              # motor force limit x the URDF effort limits (follows the plan)
    arm_urdf: ''                    # empty: the package's urdf/baxter_left_arm.urdf
    table_urdf: ''                  # empty: the package's urdf/table.urdf
    start_positions: [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0]   # left_s0..left_w2 (rad)
    start_mode: reject              # first point at 0 s away from the arm: reject|move|teleport
    velocity_tolerance: 0.01        # fraction over the velocity limits before a command is refused
    max_obstacles: 64               # most obstacles a scene may hold (larger: rejected)
    start_tolerance: 0.01           # rad treated as already at the first point
    approach_speed: 0.3             # fraction of the velocity limits for start_mode=move
    goal_tolerance: 0.02            # largest final joint error of a success (rad)
    settle_time: 0.3                # simulated s held at the final point before the report
    max_points: 100000              # a trajectory with more points is rejected before it is read
    # header.stamp of arm/joint_trajectory (sim_node's clock): 0 starts on receipt, a later
    # one is checked now and starts at its stamp (checked again then).
    late_tolerance: 0.25            # a stamp more than this (s) in the past is rejected
    max_start_delay: 30.0           # a stamp more than this (s) ahead is rejected (clock mix-up)
    # Obstacles: a body (body_radius, in the marker's text) no link may touch, inside the
    # safety distance d_k of the TOOL POINT from the centre (markers: scale.x = 2 d_k).
    # Collided = a link touching a body, the tool point closer than d_k - zone_tolerance to a
    # centre, or any link touching the table. Links inside a zone but off the body are zone
    # intrusions: reported (sim/contacts, zone_intrusions), no collision unless
    # zone_links_collide.
    tool_offset: [0.0, 0.0, 0.0]    # tool point in the left_gripper frame (m), as robot.yaml
    zone_tolerance: 0.001           # tool point collides closer than d_k - this to a centre (m)
    zone_links_collide: false       # true: any link inside a safety zone is a collision
    body_links_collide: true        # any link touching an object's body is a collision
    contact_margin: 0.0             # report links closer than this to zones and bodies (m)
    table_contact_margin: 0.002     # the same for the solid table (resting links stay ~1 mm off)
    limit_tolerance: 0.001          # tolerance on the joint limits of trajectory points (rad)
    obstacle_frames: [base, '']     # accepted header.frame_id of obstacle markers
    max_obstacle_radius: 1.0        # largest obstacle radius accepted (m)
    trail_points: 40                # tool-path spheres shown after an execution (0: none)
    publish_clock: false            # publish the simulated time on /clock
    snapshot_dir: ''                # empty: $ROS_HOME/coadapt_ros/snapshots (~/.ros/...)
    snapshot_size: [640, 480]       # snapshot width, height (pixels)
    camera_target: [0.65, 0.3, -0.1]
    camera_distance: 1.9
    camera_yaw: 60.0
    camera_pitch: -35.0
