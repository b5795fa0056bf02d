# The mixed-pixel filter's angle (PerceptionParams.flying_angle; 90 turns the filter off).
# A perception parameter: every setting runs the full step. Run, for example:
#   jaxtrack tune paper crossing near_robot merge occlusion fragment async_rig handover --space flying
#   jaxtrack tune mixed_pixels --space flying
name: flying
description: the mixed-pixel filter's angle, 60-85 degrees and off
mode: grid
params:
  flying_angle: [60.0, 70.0, 75.0, 80.0, 85.0, 90.0]
rank: [idf1, mota, velocity_rmse]
