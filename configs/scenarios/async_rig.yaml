# Unsynchronised cameras (the master clock is the scenario's 45 fps): tof_0 captures at every
# tick, tof_1 half a period (11.1 ms) later, tof_2 at half rate (22.5 fps), tof_3 is silent for
# one second (t in [3, 4) s). Every image is rendered at its camera's own capture time (robot
# and objects posed there) and written at that stamp; Recording.camera_stamps holds them.
# The arm moves near its top speed. The pendulum swings in tof_0's view, a box crosses tof_1's
# and tof_2's views, a ball is in tof_3's view during its silence. async_rig_sync is the same
# scene with all cameras in sync. 8 s at 45 fps.
name: async_rig
description: 4 cameras out of sync (tof_1 half a period late, tof_2 at half rate, tof_3 silent for 1 s), fast arm, pendulum, box, ball
duration: 8.0
fps: 45.0
robot: robolink_rl_dp5
cameras:                      # 4 x pmd pico flexx in the robot base, facing upward, tilted outward
  width: 224
  height: 171
  hfov_deg: 62.0
  vfov_deg: 45.0
  rig:
    - {name: tof_0, position: [0.247, 0.247, 0.03], azimuth_deg: 45, tilt_deg: 10, roll_deg: 90}
    - {name: tof_1, position: [-0.247, 0.247, 0.03], azimuth_deg: 135, tilt_deg: 10, roll_deg: 90, phase: 0.0111111}
    - {name: tof_2, position: [-0.247, -0.247, 0.03], azimuth_deg: 225, tilt_deg: 10, roll_deg: 90, rate: 22.5}
    - {name: tof_3, position: [0.247, -0.247, 0.03], azimuth_deg: 315, tilt_deg: 10, roll_deg: 90,
       dropouts: [[3.0, 4.0]]}
noise: {sigma_rel: 0.01, dropout: 0.005, flying_prob: 0.0}
room: {ceiling: 2.4}
workspace: {min: [-2.0, -2.0, 0.02], max: [2.0, 2.0, 2.0]}
trajectory:                   # on the -y side (tof_2 / tof_3), joint speeds up to ~2 rad/s (limit 2.16)
  joints:
    joint1: {center: 1.5708, amplitude: 0.8, period: 2.6, phase: 0.0}
    joint2: {center: 0.25, amplitude: 0.3, period: 2.0, phase: 0.5}
    joint3: {center: -1.3, amplitude: 0.4, period: 2.2, phase: 1.0}
    joint4: {center: 0.0, amplitude: 0.6, period: 2.0, phase: 0.0}
    joint5: {center: 0.0, amplitude: 1.0, period: 3.0, phase: 0.0}
objects:
  - name: pendulum              # as in the paper scenario: the swing stays in tof_0's view
    shape: {type: sphere, radius: 0.08}
    motion: {type: pendulum, pivot: [0.60, 0.60, 2.4], length: 1.0, angle0: [0.12, 0.0], rate0: [0.0, 0.094]}
  - name: box                   # from tof_1's view into tof_2's (x < 0), 0.5 m/s
    shape: {type: box, size: [0.16, 0.10, 0.08]}
    motion: {type: linear, position: [-0.7, 1.0, 1.3], velocity: [0.0, -0.5, 0.0], start: 0.5, stop: 4.5}
  - name: ball                  # in tof_3's view (x > 0, y < 0), moving through its silent second
    shape: {type: sphere, radius: 0.07}
    motion: {type: linear, position: [0.35, -0.95, 1.3], velocity: [0.15, 0.1, 0.0], start: 1.5, stop: 6.5}
