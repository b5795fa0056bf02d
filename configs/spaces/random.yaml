# Random search over the same tracking parameters (seeded): log-uniform noise, uniform gates.
name: random
description: 128 random tracking settings
mode: random
seed: 0
count: 128
params:
  r_diag: {low: 1.0e-6, high: 1.0, log: true}
  "q_diag[3:]": {low: 1.0e-4, high: 10.0, log: true}
  d_th1: {low: 0.04, high: 0.2}
  d_th2: {low: 0.1, high: 0.4}
  f_V: {low: 0.1, high: 1.0}
  f_n: {low: 0.1, high: 1.0}
  max_coast: {low: 0.05, high: 0.25}
