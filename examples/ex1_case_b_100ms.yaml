# Example 1, Case B of Tarokh & Zuck (section 4.1.2): the same tip line and elbow height as Case A,
# while wrist joint 4 is frozen at 45 deg (a failed motor). Both spare degrees of freedom are used
# for augmentation (r_o = 0: no null-space criterion). Start joints per docs/PAPER_NOTES.md (theta4 = 45 deg).
name: "Example 1, Case B (T_J = 100 ms)"
robot: puma562_extra_link
start_deg: [-45, -20, -5, 45, 50]
tasks:
  - {type: position, point: tip}      # rows x, y, z (mm)
  - {type: elbow_height}              # row h (mm)
  - {type: joint, joint: 4}           # row theta4 (deg), held at its start value
criterion: none
controller:
  period_ms: 2
  jacobian_period_ms: 100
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
