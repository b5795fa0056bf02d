# The shipped default with the interacting-multiple-model filter (motion: imm): a
# constant-velocity and a constant-acceleration Kalman filter per track, mixed each frame
# by how well each predicted the measurements (README "Robust tracking", Motion model).
# For objects that change between steady motion and accelerating (a swing, a hand, a part
# thrown or caught) without choosing one model for all of them.
name: manoeuvring
description: the shipped default with an IMM filter (constant velocity + constant acceleration, mixed by their likelihoods)
base: default
config:
  motion: imm
params:
  q_acc: [0.1, 0.1, 0.1]        # the constant-acceleration model's jerk: (m/s^2)^2 of acceleration gained per dt_nominal
  p0_acc: 4.0                   # newborn acceleration std 2 m/s^2
  imm_switch: 1.0               # model switches per second (the Markov chain between the two models)
