# A pendulum swinging across the boundary between two cameras' views, as a real rig sees it:
# its visible points fall off in tof_1 (x < 0), drop to (almost) none in the blind strip
# between the views, and rise again in tof_0 (x > 0), twice per period. 10 s at 45 fps.
name: handover
description: pendulum swinging across the blind strip between tof_1's and tof_0's views (camera handover twice per period) while the robot moves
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
  - name: pendulum
    shape: {type: sphere, radius: 0.08}
    # L = 1.2 m, bob at z ~ 1.2 m, y ~ 0.8 m: there tof_1 sees x < ~0 and tof_0 x > ~0.1; the
    # swing (x amplitude 0.30 m about x = 0.05) crosses the strip at ~1 m/s. Amplitude 0.25 rad:
    # the true period is ~0.4 % longer than the small-angle 2 pi sqrt(L / g)
    motion: {type: pendulum, pivot: [0.05, 0.80, 2.4], length: 1.2, angle0: [0.25, 0.0], rate0: [0.0, 0.05]}
