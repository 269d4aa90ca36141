# The iiwa14's flange through four poses from where the arm starts (start_deg: its first pose),
# blended 30 and 40 mm at the inner waypoints, the tool turning on the last leg: a waypoints
# segment timed by toppra within 100 mm/s and 800 mm/s^2 (pip install 'rakcd[paths]').
name: "iiwa14 blended waypoints"
robot: iiwa14
start_deg: [10, 30, -10, -60, 20, 70, 0]
tasks:
  - {type: position, point: flange}
  - {type: orientation}
criterion: joint_limits
controller: {kp: 50}
trajectory:
  - type: waypoints
    blend_mm: 30
    speed_mm_s: 100
    accel_mm_s2: 800
    points:
      - {position_mm: [649.8, 77.602, 612.291], rotvec_deg: [1.749, 158.55, 21.255]}
      - {position_mm: [749.8, 77.602, 612.291]}
      - {position_mm: [749.8, 177.602, 612.291], blend_mm: 40}
      - {position_mm: [649.8, 177.602, 562.291], axis: [0, 1, 0.1], deg: 150}
