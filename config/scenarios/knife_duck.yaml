# The paper's second scenario: the left arm carries a knife across the table; a duck toy stands
# on the demonstrated path. Base frame, metres; joint angles in rad in the order left_s0, s1,
# e0, e1, w0, w1, w2.
description: Knife carried past a duck toy
scene:
  manipulated: knife
  table: {surface_height: -0.1, borders: [[0.0, 0.8, 0.0], [0.0, -0.8, 0.0]], d_min: 0.1}
  obstacles:
    # On the lifted middle of the imitation, so the initial weights (w_E = 0) pass above it.
    # A duck beside the path where it is low (e.g. 8.5 cm off the path at 45/200 of it)
    # makes the initial adaptation clip its side, but that path still crosses the d_k
    # footprint (0.74-0.93 d_k from its axis): simulated_user.goes_around, which demands
    # >= d_k everywhere, never calls such a minimum-deviation path "around".
    - {kind: duck, center: [0.72, 0.33, -0.01], radius: 0.11}
task:
  # tool at (0.70, 0.60, -0.07), 3 cm above the table
  start: [-0.2644, -0.2667, -0.0566, 0.955, 0.0706, 0.8841, 0.0]
  # tool at (0.70, 0.05, -0.07)
  goal: [-0.9805, -0.3756, -0.1992, 1.2456, 0.2805, 0.7274, 0.0]
  duration: 10.0
