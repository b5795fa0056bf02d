# jaxtrack's shipped defaults: the paper's gates with one-to-one greedy assignment.
# Every key is optional; see jaxtrack.types.Config / Params for what each means.
name: default
description: jaxtrack defaults (greedy one-to-one assignment, the paper's gates).
robot: robolink_rl_dp5
config:
  num_cameras: 4
  image_height: 171
  image_width: 224
  assignment: greedy
  volume_mode: moments
  voxel_size: 0.05
  grid_origin: [-2.0, -2.0, -0.5]
  grid_shape: [80, 80, 60]
  max_voxels: 8192
  max_clusters: 64
  max_tracks: 32
params:
  d_th1: 0.075
  d_th2: 0.2
  f_V: 0.2
  f_n: 0.2
  dt_nominal: 0.022222222
  q_diag: [0.1, 0.1, 0.1, 10.0, 10.0, 10.0]
  r_diag: [1.0, 1.0, 1.0]
  p0_pos: 1.0
  p0_vel: 100.0
  range_min: 0.1
  range_max: 4.0
  crop_min: [-2.0, -2.0, 0.02]
  crop_max: [2.0, 2.0, 2.0]
  robot_margin: 0.02
  robot_scale: 1.0
  min_cluster_points: 10
  max_coast: 0.12                # s: a track without a measurement is predicted this long, then deleted (5 frames at 45 fps)
  max_coast_tentative: 0.12
  min_hits: 3
