# The paper's method, with exactly the paper's values where it states them
# ("Depth-data-based object cluster tracking and velocity estimation in robot workspace").
# Values the paper does not give are jaxtrack's defaults and say so.
name: paper
description: Algorithm 1 as written (paper assignment) with the paper's gates, Q and R.
robot: robolink_rl_dp5          # the paper's igus robolink RL-DP5
config:
  num_cameras: 4                # paper: 4 x pmd pico flexx ToF in the robot base
  image_height: 171             # paper: 224 x 171 px
  image_width: 224
  assignment: paper             # paper Alg. 1: "the first element is chosen"; one cluster may match several tracks
  gating: fixed                 # paper: fixed gates d_th1 / d_th2, f_V, f_n
  split_merges: false           # paper: no merge or fragment handling
  volume_mode: moments          # paper: V = cluster volume, not defined; jaxtrack: box with the points' second moments (voxel counts jump >20 % per frame and break f_V)
  voxel_size: 0.05              # not in the paper (no cluster distance threshold given); jaxtrack default 5 cm
  max_clusters: 64              # jaxtrack capacity
  max_tracks: 32                # jaxtrack capacity
params:
  d_th2: 0.2                    # paper: d_th2 = 0.2 m (no velocity yet)
  d_th1: 0.075                  # paper: d_th1 = 0.075 m (velocity known, position predicted)
  f_V: 0.2                      # paper: f_V = 0.2
  f_n: 0.2                      # paper: f_n = 0.2
  dt_nominal: 0.022222222       # paper: T_s (printed 222 ms; the 45 fps camera and the paper's 9 m/s and 3.4 m/s give 1/45 s)
  q_diag: [0.1, 0.1, 0.1, 10.0, 10.0, 10.0]   # paper: Q = diag(0.1, 0.1, 0.1, 10, 10, 10)
  r_diag: [1.0, 1.0, 1.0]       # paper: R = I_3
  p0_pos: 1.0                   # not in the paper; jaxtrack: P0 position block = R
  p0_vel: 100.0                 # not in the paper; jaxtrack: velocity unknown at birth
  view_gain: 0.0                # paper: every centroid change is motion
  face_gain: 0.0                # paper: the visible-surface centroid is the measurement
  cut_gain: 0.0                 # paper: no extra noise along a cut
  round_fit: 0.0                # paper: round objects are measured by their centroid too
  range_min: 0.1                # paper: camera range 0.1-4 m
  range_max: 4.0
  crop_min: [-2.0, -2.0, 0.02]  # not in the paper; jaxtrack: floor cut 2 cm above the base plane
  crop_max: [2.0, 2.0, 2.0]     # paper: a ceiling height cut (value not given); jaxtrack 2.0 m
  robot_margin: 0.02            # paper: "all points inside and on the model are removed"; jaxtrack pads by 2 cm
  robot_sigmas: 0.0              # paper: a fixed margin, whatever the depth noise
  robot_scale: 1.0
  robot_shell: 0.0               # paper: every cluster may start a track
  flying_angle: 90.0            # paper: no mixed-pixel filter (90 turns it off)
  min_cluster_points: 10        # not in the paper; jaxtrack noise floor
  max_coast: 0.12               # the paper never deletes tracks; jaxtrack deletes after 0.12 s (5 frames at 45 fps) without a measurement
  max_coast_tentative: 0.12    # the same for tentative tracks
  max_hidden: 0.0               # paper: no notion of a camera drop-out
  min_hits: 3                   # not in the paper; jaxtrack confirms after 3 hits
