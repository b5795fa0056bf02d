# A robot cell as a user's rig sees it: walls just outside the tracker's default crop box and
# a 2.4 m ceiling in view, a person walking past, two balls thrown across the cell (4-5 m/s),
# the arm moving fast, 30 fps, three cameras in another layout (two on the walls looking down
# at the robot, one in the base looking up). The robot is DRAWN from another model than the
# tracker filters with: the real RL-DP5's visual meshes when the project's shared data are
# present (each connected mesh part as its 26-DOP), else jaxtrack's primitive visual model of
# the built-in robot (rounded hubs and tubes inside the collision boxes); which one is recorded
# in the recording's meta.render_robot. No floor plane: the floor is dark (no ToF return).
# 8 s at 30 fps.
name: workcell
description: walls and ceiling in view, a walking person, two thrown balls, fast arm drawn from its visual model, 3 cameras at 30 fps
duration: 8.0
fps: 30.0
robot: robolink_rl_dp5
render_robot:
  urdf: ["shared:robots/igus_robolink_rl_dp_5/igus_robolink_rl_dp_5.urdf", "builtin:robolink_rl_dp5_visual"]
  geometry: visual
cameras:                      # generic ToF cameras, 70 x 55 deg
  width: 212
  height: 160
  hfov_deg: 70.0
  vfov_deg: 55.0
  rig:
    - {name: cam_wall_east, position: [1.9, 1.3, 1.9], look_at: [0.2, 0.1, 0.7]}
    - {name: cam_wall_west, position: [-1.7, 1.5, 2.0], look_at: [0.0, -0.1, 0.8]}
    - {name: cam_base, position: [0.247, -0.247, 0.03], azimuth_deg: 315, tilt_deg: 10, roll_deg: 90}
noise: {sigma_rel: 0.01, dropout: 0.005, flying_prob: 0.02, flying_edge: 0.05}
room:
  ceiling: 2.4
  walls:
    - {name: wall_east, normal: [1, 0, 0], offset: 2.1}
    - {name: wall_west, normal: [1, 0, 0], offset: -2.1}
    - {name: wall_north, normal: [0, 1, 0], offset: 2.1}
    - {name: wall_south, normal: [0, 1, 0], offset: -2.1}
workspace: {min: [-2.0, -2.0, 0.02], max: [2.0, 2.0, 2.0]}
trajectory:                   # fast: joint speeds up to ~1.6 rad/s (limit 2.16)
  joints:
    joint1: {center: 0.0, amplitude: 1.0, period: 4.0, phase: 0.0}
    joint2: {center: 0.3, amplitude: 0.3, period: 3.0, phase: 0.5}
    joint3: {center: -1.0, amplitude: 0.4, period: 3.5, phase: 1.0}
    joint4: {center: 0.0, amplitude: 0.8, period: 3.0, phase: 0.0}
    joint5: {center: 0.0, amplitude: 1.5, period: 4.0, phase: 0.0}
objects:
  - name: person                # 1.74 m tall (capsule r 0.2 m), walking past at ~0.4 m/s, >= 0.9 m from the base
    shape: {type: capsule, radius: 0.2, length: 1.34}
    motion:
      type: spline
      times:  [0.0, 2.0, 4.0, 6.0, 8.0]
      points: [[1.45, -0.9, 0.87], [1.15, 0.1, 0.87], [0.85, 0.85, 0.87], [0.15, 1.25, 0.87], [-0.65, 1.2, 0.87]]
  - name: ball_1                # thrown over the robot
    shape: {type: sphere, radius: 0.035}
    motion: {type: ballistic, position: [-1.2, 0.9, 1.0], velocity: [3.0, -1.2, 2.8], start: 1.0, stop: 1.75}
  - name: ball_2
    shape: {type: sphere, radius: 0.035}
    motion: {type: ballistic, position: [1.3, -1.0, 1.4], velocity: [-3.2, 1.6, 1.5], start: 4.0, stop: 4.6}
