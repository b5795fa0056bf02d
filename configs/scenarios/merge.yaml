# Two objects passing 5-10 cm apart, so that their points fall into one cluster of 5 cm
# voxels for a while, then separating again: two boxes passing each other in opposite
# directions (7 cm between their sides, t ~ 2-3.5 s) and two balls converging, travelling
# side by side 6 cm apart for about a second and diverging (t ~ 5.5-8 s). 10 s at 45 fps.
name: merge
description: two boxes passing 7 cm apart in opposite directions, then two balls converging to 6 cm, travelling together and diverging
duration: 10.0
fps: 45.0
robot: robolink_rl_dp5
cameras:                      # 4 x pmd pico flexx in the robot base, facing upward, tilted outward
  width: 224
  height: 171
  hfov_deg: 62.0
  vfov_deg: 45.0
  rig:
    - {name: tof_0, position: [0.247, 0.247, 0.03], azimuth_deg: 45, tilt_deg: 10, roll_deg: 90}
    - {name: tof_1, position: [-0.247, 0.247, 0.03], azimuth_deg: 135, tilt_deg: 10, roll_deg: 90}
    - {name: tof_2, position: [-0.247, -0.247, 0.03], azimuth_deg: 225, tilt_deg: 10, roll_deg: 90}
    - {name: tof_3, position: [0.247, -0.247, 0.03], azimuth_deg: 315, tilt_deg: 10, roll_deg: 90}
noise: {sigma_rel: 0.01, dropout: 0.005, flying_prob: 0.0}
room: {ceiling: 2.4}
workspace: {min: [-2.0, -2.0, 0.02], max: [2.0, 2.0, 2.0]}
trajectory:                   # the paper's arm motion, on the -y side
  joints:
    joint1: {center: 1.5708, amplitude: 0.6, period: 10.0, phase: 0.0}
    joint2: {center: 0.25, amplitude: 0.25, period: 7.0, phase: 0.5}
    joint3: {center: -1.3, amplitude: 0.35, period: 9.0, phase: 1.0}
    joint4: {center: 0.0, amplitude: 0.5, period: 6.0, phase: 0.0}
    joint5: {center: 0.0, amplitude: 1.0, period: 8.0, phase: 0.0}
objects:
  - name: box_a                 # along +x at y = 0.55; meets box_b at x = -0.3, t = 2.8 s
    shape: {type: box, size: [0.20, 0.12, 0.10]}
    motion: {type: linear, position: [-1.14, 0.55, 1.30], velocity: [0.30, 0.0, 0.0], start: 0.0, stop: 5.0}
  - name: box_b                 # along -x at y = 0.55 + 0.12 + 0.07: sides 7 cm apart
    shape: {type: box, size: [0.20, 0.12, 0.10]}
    motion: {type: linear, position: [0.54, 0.74, 1.30], velocity: [-0.30, 0.0, 0.0], start: 0.0, stop: 5.0}
  - name: ball_c                # centres 0.20 m apart in y at t = 6.2-7.2 s: surfaces 6 cm apart
    shape: {type: sphere, radius: 0.07}
    motion:
      type: spline
      times:  [4.5, 5.5, 6.2, 6.7, 7.2, 8.0, 9.5]
      points: [[0.05, 0.30, 1.35], [0.25, 0.46, 1.35], [0.40, 0.55, 1.35], [0.51, 0.55, 1.35], [0.62, 0.55, 1.35],
               [0.78, 0.46, 1.35], [1.00, 0.25, 1.35]]
  - name: ball_d                # mirror image of ball_c about y = 0.65
    shape: {type: sphere, radius: 0.07}
    motion:
      type: spline
      times:  [4.5, 5.5, 6.2, 6.7, 7.2, 8.0, 9.5]
      points: [[0.05, 1.00, 1.35], [0.25, 0.84, 1.35], [0.40, 0.75, 1.35], [0.51, 0.75, 1.35], [0.62, 0.75, 1.35],
               [0.78, 0.84, 1.35], [1.00, 1.05, 1.35]]
