# jaxtrack's shipped defaults: the paper's pipeline with the field's tools for rigs it was
# never tuned on (README "Robust tracking"). Every key is optional; see jaxtrack.types.Config
# and Params for what each means. Only the camera rate differs between recordings, and the
# tracker reads it from the stamps (dt_nominal is the unit of q_diag, not the frame rate).
name: default
description: innovation-covariance and box gating, merge splitting, fragment folding and robot bridges, view-change re-anchoring, round objects measured by their centre, a quiet/manoeuvring pair of motion models, a self-filter margin that grows with the depth noise, coasting in seconds that camera drop-outs do not cut short.
robot: robolink_rl_dp5
config:
  num_cameras: 4
  image_height: 171
  image_width: 224
  assignment: greedy            # one-to-one, lowest negative log-likelihood first
  gating: mahalanobis           # chi-square gate on the innovation covariance, or predicted-box overlap
  motion: imm                   # both a quiet constant-acceleration model (swings, falls) and a constant-velocity one that takes over when the velocity jumps, mixed by their likelihoods (README "Motion model")
  split_merges: true            # a cluster two confirmed tracks claim is split voxel by voxel; fragments fold in
  volume_mode: moments
  voxel_size: 0.05
  grid_origin: [-2.0, -2.0, -0.5]
  grid_shape: [80, 80, 60]
  max_voxels: 8192
  max_clusters: 64
  max_tracks: 32
params:
  d_th1: 0.075                  # fixed gates: used only with gating: fixed
  d_th2: 0.2
  f_V: 0.2
  f_n: 0.2
  gate_chi2: 16.27              # 99.9 % quantile of chi-square with 3 degrees of freedom
  box_pad: 0.05                 # m: one voxel of slack around the predicted box
  dt_nominal: 0.022222222       # s: the period q_diag is given per (scaled by the real dt)
  q_diag: [1.0e-6, 1.0e-6, 1.0e-6, 0.1, 0.1, 0.1]   # velocity random walk 0.32 m/s per 1/45 s (the constant-velocity model: jumps)
  q_acc: [0.1, 0.1, 0.1]        # the constant-acceleration model's jerk: (m/s^2)^2 of acceleration gained per dt_nominal
  p0_acc: 4.0                   # newborn acceleration std 2 m/s^2
  imm_switch: 1.0               # model switches per second
  imm_quiet: 0.001              # the constant-acceleration model's velocity noise: 0.1 % of q_diag's (0.01 m/s per 1/45 s), for tracks whose last view was precise (a round object's centre, a whole view); tracks seen cut or in part keep q_diag in both models
  r_diag: [1.0e-4, 1.0e-4, 1.0e-4]                  # 1 cm on the visible-surface centroid
  p0_pos: 1.0e-4                # newborn position variance = R
  p0_vel: 9.0                   # newborn velocity std 3 m/s: the first gate admits ~12 m/s entries
  view_gain: 1.0                # a full camera handover re-anchors the position without touching velocity
  face_gain: 1.0                # a view cut short on one side is measured beyond its cut, by the remembered spread (see README)
  cut_gain: 1.0                 # ... and uninformative along the cut: predicted there, measured across it
  round_fit: 0.1                # a round object (its whole views fit a sphere within 10 % of its radius) is measured by the sphere's centre
  range_min: 0.1
  range_max: 4.0
  crop_min: [-2.0, -2.0, 0.02]
  crop_max: [2.0, 2.0, 2.0]
  robot_margin: 0.02
  depth_noise: 0.01             # the cameras' depth noise, 1 % of the depth (sigma)
  robot_sigmas: 3.0             # the self-filter's margin grows by 3 sigma of it (9 cm more at 3 m)
  robot_scale: 1.0
  robot_shell: 0.05              # m the real robot may stick out of its model: clusters within margin + shell of it start no track
  flying_angle: 70.0            # deg: a pixel jumping in depth to both neighbours along a row or column by more than a
                                # surface 70 deg off face-on would (+ 3 sigma of noise) is a mixed ("flying") pixel: removed
  min_cluster_points: 10
  max_coast: 0.6                # s: a confirmed track is predicted this long without a measurement
  max_coast_tentative: 0.05     # s: one seen fewer than max(min_hits, 2) times is dropped at its third miss at 45 fps
  max_hidden: 2.0               # s a coast may last longer while the cameras that cover the track deliver nothing
  min_hits: 1                   # reported from its first frame (a blip still dies after max_coast_tentative)
