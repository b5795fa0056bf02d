# The interacting-multiple-model filter (motion: imm): how quiet its velocity noise may be
# (the velocity block of Q, which both models share) when a constant-acceleration model
# (its jerk q_acc) takes the manoeuvres, and how often a track switches between the models
# (imm_switch, per second).
# Run: jaxtrack tune paper crossing near_robot merge occlusion fragment async_rig mixed_pixels handover
#        --holdout handover --space imm --config manoeuvring
# (workcell has another rig: tune it on its own)
name: imm
description: IMM filter, velocity noise (both models) x q_acc x switch rate (4 x 5 x 3 grid)
mode: grid
params:
  "q_diag[3:]": [3.0e-3, 1.0e-2, 3.0e-2, 1.0e-1]      # per 1/45 s (default 0.1)
  q_acc: [0.03, 0.1, 0.3, 1.0, 3.0]                  # (m/s^2)^2 per 1/45 s
  imm_switch: [0.3, 1.0, 3.0]                        # switches per second
rank: [idf1, mota, velocity_rmse]
