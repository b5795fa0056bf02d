# When a track is reported (LifeParams.min_hits: confirmed after this many matched frames).
# Whatever it is, a track seen fewer than max(min_hits, 2) times dies after
# max_coast_tentative. A tracking parameter: the perception runs once. Run, for example:
#   jaxtrack tune paper crossing near_robot merge occlusion fragment async_rig handover mixed_pixels --space confirmation
name: confirmation
description: confirmation after 1, 2 or 3 matched frames
mode: grid
params:
  min_hits: [1, 2, 3]
rank: [idf1, mota, velocity_rmse]
