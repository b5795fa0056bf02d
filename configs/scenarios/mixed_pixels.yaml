# crossing as a time-of-flight camera sees it: a pixel that straddles a depth discontinuity
# (an object's silhouette against the ceiling, the arm against the room) returns a blend of
# the near and the far surface and floats in the free space between them ("flying" or
# mixed pixels). Half the pixels at every jump of more than 5 cm fly here, at a uniform
# blend; the depth noise is 1.5 % and 1 % of the returns drop out. Without a mixed-pixel
# filter they form clusters in free space around every silhouette: the paper's pipeline
# starts false tracks on them in every frame (PerceptionParams.flying_angle).
base: crossing
name: mixed_pixels
description: crossing with time-of-flight mixed pixels at every depth discontinuity (half of them fly)
noise: {sigma_rel: 0.015, dropout: 0.01, flying_prob: 0.5, flying_edge: 0.05}
