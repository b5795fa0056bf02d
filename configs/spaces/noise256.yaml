# 256 settings of the filter noise that jaxtrack fit fits (R and the velocity block of Q; the
# position block of Q stays at the config's): the grid the fit is compared against in the
# README ("Tuning without ground truth"). 16 x 16 log grid. A scalar fills every entry of the slice.
# Run: jaxtrack tune paper --space noise256 --config default
name: noise256
description: R and the velocity block of Q, 16 x 16 log grid (the grid jaxtrack fit is compared with)
mode: grid
params:
  r_diag: {low: 1.0e-6, high: 1.0, num: 16, log: true}       # m^2
  "q_diag[3:]": {low: 1.0e-4, high: 10.0, num: 16, log: true}  # per 1/45 s
rank: [idf1, mota, velocity_rmse]
