# Kalman filter noise (tracking only). A scalar fills every entry of the slice:
# "q_diag[3:]" is the velocity block of Q (per nominal period), r_diag the measurement noise (m^2).
# The paper's R = I_3 means a 1 m standard deviation on a centroid measured to millimetres.
# 6 x 6 x 3 = 108 settings. Run: jaxtrack tune paper --space kalman --config paper
name: kalman
description: process noise Q (position and velocity blocks) and measurement noise R
mode: grid
params:
  r_diag: {low: 1.0e-5, high: 1.0, num: 6, log: true}
  "q_diag[3:]": {low: 1.0e-4, high: 10.0, num: 6, log: true}
  "q_diag[:3]": [1.0e-6, 1.0e-4, 0.1]
rank: [idf1, mota, velocity_rmse]
