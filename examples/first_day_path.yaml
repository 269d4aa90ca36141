# A robot user's first day: a blended path. Four tool positions from the arm's start pose
# (start_deg: the first waypoint; rakc start --approach goes there first), the orientation kept,
# the corners rounded with 20 mm blends so the tool does not stop at them: a waypoints segment
# timed by toppra within 100 mm/s and 500 mm/s^2 (pip install 'rakcd[paths]'). rakc teach
# FILE --form waypoints writes such a job from poses you jog the arm to.
name: "first day: a blended path"
robot: puma562
start_deg: [-30, -40, 10, 0, 60, 0]
tasks:
  - {type: position}
  - {type: orientation}
controller: {kp: 50}
trajectory:
  - type: waypoints
    blend_mm: 20
    speed_mm_s: 100
    accel_mm_s2: 500
    points:
      - {position_mm: [183.627, 66.149, 691.194], rotvec_deg: [7.852, 29.305, -29.305]}
      - {position_mm: [263.627, 66.149, 691.194]}
      - {position_mm: [263.627, 146.149, 691.194]}
      - {position_mm: [183.627, 146.149, 651.194]}
