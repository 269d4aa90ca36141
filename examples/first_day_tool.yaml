# A robot user's first day: from the arm's start pose (start_deg: rakc start --approach goes
# there first), 30 mm along the tool's own z axis (frame: tool), then a 90 deg turn about that
# axis along the shortest rotation (rotate), which keeps the axis where it points.
name: "first day: along and about the tool's axis"
robot: puma562
start_deg: [-30, -40, 10, 0, 60, 0]
tasks:
  - {type: position}
  - {type: orientation}
controller: {kp: 50}
trajectory:
  - {type: cycloidal, rows: [x, y, z], by: [0, 0, 30], frame: tool, duration_s: 1.5}
  - {type: rotate, axis: [0, 0, 1], frame: tool, deg: 90, duration_s: 2, start_s: 1.5}
duration_s: 4
