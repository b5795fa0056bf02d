# The shipped default's quiet / manoeuvring pair and its round-object measurement: how quiet
# the constant-acceleration model's velocity noise is (imm_quiet, a share of q_diag's), its
# jerk (q_acc) and the roundness threshold (round_fit; 0 measures every object by its
# centroid). The default (imm_quiet 0.001, q_acc 0.1, round_fit 0.1) was chosen by
# reasoning, not by this sweep: run it with handover held out to check it.
# Run: jaxtrack tune paper crossing near_robot merge occlusion fragment async_rig mixed_pixels handover
#        --holdout handover --space quiet --config default
name: quiet
description: the default's IMM pair and round objects, imm_quiet x q_acc x round_fit (4 x 3 x 2 grid)
mode: grid
params:
  imm_quiet: [1.0e-4, 1.0e-3, 1.0e-2, 1.0e-1]        # share of q_diag's velocity noise (default 0.001)
  q_acc: [0.03, 0.1, 0.3]                             # (m/s^2)^2 per 1/45 s (default 0.1)
  round_fit: [0.0, 0.1]                               # 0: centroids only (default 0.1)
rank: [idf1, mota, velocity_rmse]
