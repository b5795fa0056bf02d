# Point-cloud input (e.g. one PointCloud2 camera) instead of depth images: num_cameras: 0
# and a cloud capacity max_points. `jaxtrack track` sets both from the recording; from
# Python, pad clouds of any size with jaxtrack.Frame.from_points(points, capacity=config).
name: clouds
description: jaxtrack defaults for point-cloud input (no depth images).
base: default
config:
  num_cameras: 0
  max_points: 307200
