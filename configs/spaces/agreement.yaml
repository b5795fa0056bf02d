# The agreement study (jaxtrack agreement): how close each label-free objective's pick
# comes to the truth-best on every simulated scenario. A 5 x 5 log grid over the filter's
# noise around the default config (measurement noise R, velocity block of Q; the position
# block of Q stays at the config's): small enough to sweep every scenario on a laptop CPU.
# Run: jaxtrack agreement paper crossing near_robot merge occlusion handover fragment workcell async_rig
#        --space agreement --config default
name: agreement
description: R and the velocity block of Q, 5 x 5 log grid (the objectives' agreement with the truth)
mode: grid
params:
  r_diag: [1.0e-5, 1.0e-4, 1.0e-3, 1.0e-2, 1.0e-1]     # m^2 (default 1e-4: 1 cm)
  "q_diag[3:]": [1.0e-3, 1.0e-2, 1.0e-1, 1.0, 10.0]    # per 1/45 s (default 0.1)
rank: [idf1, mota, velocity_rmse]
