# The shipped default's interacting-multiple-model filter with both models sharing q_diag's
# velocity noise (imm_quiet: 1), as motion: imm was before 2026-12-25 (README "Robust
# tracking", Motion model). The default's quiet constant-acceleration model (imm_quiet
# 0.001) follows smooth accelerations with little noise; here both models are as noisy as
# the constant-velocity one, for sensors whose centroids jitter by a centimetre or more.
name: manoeuvring
description: the shipped default with both IMM models sharing q_diag (imm_quiet 1)
base: default
config:
  motion: imm
params:
  q_acc: [0.1, 0.1, 0.1]        # the constant-acceleration model's jerk: (m/s^2)^2 of acceleration gained per dt_nominal
  p0_acc: 4.0                   # newborn acceleration std 2 m/s^2
  imm_switch: 1.0               # model switches per second (the Markov chain between the two models)
  imm_quiet: 1.0                # both models keep q_diag's velocity noise
