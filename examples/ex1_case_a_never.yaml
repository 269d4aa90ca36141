# Example 1, Case A of Tarokh & Zuck (section 4.1.1): the modified PUMA (joints 1-5 move the tip of a
# 250 mm link) tracks a 720 mm straight line in 2 s while its elbow drops to height 0 in 1 s;
# the spare degree of freedom keeps the joints near the centre of their limits (eq 44).
# The pseudoinverse is computed once, at Theta(0), and never again (T_J = infinity).
name: "Example 1, Case A (T_J = never)"
robot: puma562_extra_link
start_deg: [-45, -20, -5, 0, 50]
tasks:
  - {type: position, point: tip}      # rows x, y, z (mm)
  - {type: elbow_height}              # row h (mm)
criterion: {type: joint_limits, gamma: 1.0}
controller:
  period_ms: 2
  jacobian_period_ms: never
  delay: true
  alpha: 1.0e+9
  sigma: 0.7
  kp: 0
  k0: 0
  beta0: 0.007
  w0: 0.015
trajectory:
  - {type: cycloidal, rows: [x, y, z], to: [500, 500, 500], duration_s: 2}
  - {type: cycloidal, rows: [h], to: [0], duration_s: 1}
duration_s: 3
