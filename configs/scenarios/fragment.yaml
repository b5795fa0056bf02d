# A board resting on the moving forearm and sliding along it (5 mm above the forearm's
# collision box): seen from below, the forearm hides the board's middle and the self-filter
# margin (2 cm) removes the strips next to the arm, so the cameras' points of the board
# fall into two pieces, one on each side of the arm (as the arm swings, the piece on tof_1's
# side leaves tof_0's view for ~1 s around t = 2 s and comes back). 10 s at 45 fps.
name: fragment
description: a board lying on the moving forearm and sliding along it, cut into two pieces by the arm and the self-filter margin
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
trajectory:                   # forearm about horizontal along azimuth ~45 deg (over tof_0), moving
  joints:
    joint1: {center: -0.785, amplitude: 0.3, period: 9.0, phase: 0.0}
    joint2: {center: 0.4, amplitude: 0.1, period: 7.0, phase: 0.0}
    joint3: {center: -0.4, amplitude: 0.1, period: 6.0, phase: 1.0}
    joint4: {center: 0.0, amplitude: 0.1, period: 5.0, phase: 0.0}   # more would swing the wrist into the board
    joint5: {center: 0.0, amplitude: 1.0, period: 8.0, phase: 0.0}
objects:
  - name: board
    # link_5 frame: x points down (away from the board) at this pose, z along the forearm; the
    # forearm box spans |x| <= 0.0617, |y| <= 0.0576, z in [-0.071, 0.330]. The board (1 cm thick,
    # 36 cm across the arm, 12 cm along it) lies on the x = -0.0617 face with a 5 mm gap and
    # slides along z between 0.13 and 0.26 (nearer the elbow it would hit the upper arm); all of
    # its edge faces above the arm lie within the 2 cm margin, so nothing bridges the two pieces
    shape: {type: box, size: [0.01, 0.36, 0.12]}
    motion:
      type: link_path
      link: link_5
      times:  [0.0, 2.0, 4.5, 7.0, 10.0]
      points: [[-0.0717, 0.0, 0.13], [-0.0717, 0.0, 0.16], [-0.0717, 0.0, 0.26], [-0.0717, 0.01, 0.14],
               [-0.0717, 0.0, 0.20]]
