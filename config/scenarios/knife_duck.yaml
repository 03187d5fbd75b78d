# The paper's second scenario: the left arm carries a knife across the table; a duck toy
# stands just beside the demonstrated path. Base frame, metres; joint angles in rad in the
# order left_s0, s1, e0, e1, w0, w1, w2.
description: Knife carried past a duck toy
scene:
  manipulated: knife
  table: {surface_height: -0.1, borders: [[0.0, 0.8, 0.0], [0.0, -0.8, 0.0]], d_min: 0.1}
  obstacles:
    # Beside the imitation where it is still low: 8 cm to +x (towards the arm's outside) of
    # its tool point at sample 52 of 200, (0.720, 0.546, 0.015), centre 7 cm above the table.
    # The imitation clips the safety sphere (d_k = 0.1 m) and its hand the duck's body
    # (body_radius 0.07 m); 13 cm from the start, so that the hand (4 cm in radius) starts
    # clear of the body. The initial weights (w_E = 0) slide along the sphere's side, off the
    # duck's footprint (0.75 d_k, see simulated_user.goes_around): around. A user who wants
    # the knife above it can teach that.
    - {kind: duck, center: [0.802, 0.525, -0.03], radius: 0.1, body_radius: 0.07}
task:
  # tool at (0.70, 0.60, -0.07), 3 cm above the table
  start: [-0.2644, -0.2667, -0.0566, 0.955, 0.0706, 0.8841, 0.0]
  # tool at (0.70, 0.05, -0.07)
  goal: [-0.9805, -0.3756, -0.1992, 1.2456, 0.2805, 0.7274, 0.0]
  duration: 10.0
