# The iiwa14 with its tool pointing straight down (joints 0, 30, 0, -60, 0, 90, 0 deg: R = Ry(180 deg)),
# moving 100 mm in x, y and -z while holding that orientation, with the paper's equivalent-axis
# orientation rows (eqs 55-57). It diverges: the equivalent-axis vector wraps from +pi k to -pi k at a
# 180 deg rotation and its Jacobian L(phi) is singular there (issue 14 §2). `rakc sim` names the
# cause; the same job with `representation: rotation_vector` (the default) tracks within 0.4 mm.
name: "iiwa14 tool down, equivalent axis (diverges)"
robot: iiwa14
start_deg: [0, 30, 0, -60, 0, 90, 0]
tasks:
  - {type: position, point: flange}
  - {type: orientation, representation: equivalent_axis}
criterion: joint_limits
trajectory:
  - {type: cycloidal, rows: [x, y, z], by: [100, 100, -100], duration_s: 2}
duration_s: 3
