# The shipped default with the constant-acceleration motion model: the state is [p; v; a]
# and the velocity follows objects that accelerate (a swing, a fall, a hand braking) without
# the constant-velocity filter's lag, at the price of noisier velocities on steady motion
# (README "Robust tracking", Motion model).
name: accelerating
description: the shipped default with a constant-acceleration Kalman filter (state p, v, a; continuous white jerk q_acc)
base: default
config:
  motion: ca
params:
  q_acc: [0.1, 0.1, 0.1]        # (m/s^2)^2 of acceleration gained per dt_nominal: 2.1 m/s^2 per second (sigma)
  p0_acc: 4.0                   # newborn acceleration std 2 m/s^2
