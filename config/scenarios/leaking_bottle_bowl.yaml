# The paper's first scenario (Section V-B): the left arm carries a leaking bottle across the
# table from its left side towards the middle; a bowl with food stands on the demonstrated path.
# Base frame, metres; joint angles in rad in the order left_s0, s1, e0, e1, w0, w1, w2.
description: Leaking bottle carried past a bowl
scene:
  manipulated: leaking_bottle
  table: {surface_height: -0.1, borders: [[0.0, 0.8, 0.0], [0.0, -0.8, 0.0]], d_min: 0.1}
  obstacles:
    # midway between start and goal, sitting on the table, on the imitation's path (which
    # crosses y = 0.28 at x = 0.773 with the shipped demonstrations); radius = d_k, the tool's
    # minimum safety distance from its centre; body_radius: the bowl itself, which no link of
    # the arm may enter
    - {kind: bowl, center: [0.77, 0.28, -0.03], radius: 0.13, body_radius: 0.1}
task:
  # tool (gripper point, pointing down) at (0.75, 0.55, -0.07), 3 cm above the table: 1 cm
  # above the adaptation's default table margin (2 cm, which keeps the hand, up to ~20 deg
  # tilted on the way, off the table)
  start: [-0.3519, -0.1893, -0.0736, 0.7813, 0.087, 0.9811, 0.0]
  # tool at (0.75, 0.0, -0.07)
  goal: [-1.046, -0.2199, -0.2115, 0.8725, 0.2567, 0.9391, 0.0]
  duration: 10.0
