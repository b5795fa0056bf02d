# Objects passing behind the moving arm as the cameras see it: the arm reaches out
# horizontally over tof_0 (azimuth 45 deg) and an object crossing above it, where only tof_0
# sees it, disappears from every camera for ~0.4 s: a ball at t ~ 3 s and a box the other
# way at t ~ 7 s. 10 s at 45 fps.
name: occlusion
description: a ball and then a box passing above the outstretched, moving arm, hidden from every camera for ~0.4 s each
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
trajectory:                   # forearm horizontal at z ~ 0.5 m over tof_0, swinging between azimuths 36 and 54 deg;
                              # joint1 turns round (and joint2, joint4 pass their centres) at t = 3 s and
                              # t = 7 s, when the objects cross
  joints:
    joint1: {center: -0.785, amplitude: 0.15, period: 8.0, phase: -3.927}
    joint2: {center: 0.0, amplitude: 0.05, period: 4.0, phase: -4.712}
    joint3: {center: 0.0, amplitude: 0.05, period: 6.0, phase: 0.0}
    joint4: {center: 0.0, amplitude: 0.4, period: 4.0, phase: -4.712}
    joint5: {center: 0.0, amplitude: 1.0, period: 6.0, phase: 0.0}
objects:
  - name: ball                  # counter-clockwise, tangential at radius ~0.55 m, z = 1.15 m, 0.31 m/s;
    shape: {type: sphere, radius: 0.05}   # behind the arm as tof_0 sees it at t = 3 s
    motion: {type: linear, position: [0.8857, 0.0302, 1.15], velocity: [-0.2495, 0.1840, 0.0], start: 0.5, stop: 5.5}
  - name: box                   # clockwise, z = 1.15 m, 0.34 m/s; behind the arm at t = 7 s
    shape: {type: box, size: [0.10, 0.06, 0.05]}
    motion: {type: linear, position: [0.0916, 0.8025, 1.15], velocity: [0.2018, -0.2737, 0.0], start: 5.0, stop: 9.8}
