# Example 2 of Tarokh & Zuck (section 4.2): the standard 6-joint PUMA tracks position and orientation
# of its plate along a tilted spiral that becomes a 300 mm circle (eqs 45-47), holding an object
# upward (final orientation (0, 0, 0)), and passes the wrist singularity repeatedly.
# phi1 = -35 deg: the sign correction of eq 45 (docs/PAPER_NOTES.md) (as printed, the circle leaves the workspace).
name: "Example 2, spiral-circle with orientation (T_J = 100 ms)"
robot: puma562
start_deg: [0, 0, 0, 0, 30, 0]
tasks:
  - {type: position, point: plate}    # rows x, y, z (mm)
  - {type: orientation, representation: equivalent_axis}   # rows rx, ry, rz (deg): the paper's eqs 55-57
criterion: none
controller:
  period_ms: 2
  jacobian_period_ms: 100
  delay: true
  alpha: 1.0e+7
  sigma: 1.5
  kp: 0
  k0: 0
  beta0: 0.01
  w0: 0.025
trajectory:
  - type: spiral_circle
    radius_mm: 300
    period_s: 5
    phi1_deg: -35
    phi2_deg: 20
    direction: -1
    orientation_to_deg: [0, 0, 0]
duration_s: 10
