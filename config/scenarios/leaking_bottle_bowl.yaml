# The paper's first scenario (Section V-B): the left arm carries a leaking bottle across the
# table from its left side towards the middle; a bowl with food stands on the demonstrated path.
# Base frame, metres; joint angles in rad in the order left_s0, s1, e0, e1, w0, w1, w2.
description: Leaking bottle carried past a bowl
scene:
  manipulated: leaking_bottle
  table: {surface_height: -0.1, borders: [[0.0, 0.8, 0.0], [0.0, -0.8, 0.0]], d_min: 0.1}
  obstacles:
    # midway between start and goal, sitting on the table; radius = d_k, the tool's minimum
    # safety distance from its centre
    - {kind: bowl, center: [0.75, 0.28, -0.03], radius: 0.13}
task:
  # tool (gripper point, pointing down) at (0.75, 0.55, -0.08), 2 cm above the table
  start: [-0.3528, -0.1622, -0.0731, 0.7538, 0.0868, 0.9813, 0.0]
  # tool at (0.75, 0.0, -0.08)
  goal: [-1.0485, -0.1944, -0.2098, 0.8481, 0.2564, 0.9372, 0.0]
  duration: 10.0
