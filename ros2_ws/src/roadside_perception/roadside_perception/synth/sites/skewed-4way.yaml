# A skewed four-way: the north-south road crosses at 70 degrees (skew 20 degrees) with two
# 3.25 m lanes per direction and a 2 m median; the east-west road has one 3.5 m lane per
# direction. The camera is on a 6.5 m pole at the south-east corner, looking north-west.
format: roadside-site
version: 1
site_id: synthetic-skewed-4way
layout:
  kind: 4way
  skew_deg: 20.0
  east_west: {lanes_per_direction: 1, lane_width_m: 3.5}
  north_south: {lanes_per_direction: 2, lane_width_m: 3.25, median_m: 2.0}
  curb_radius_m: 6.0
  crosswalk_m: [10.0, 13.0]
  stop_line_m: 14.0
camera:
  width: 640
  height: 480
  fps: 10.0
  lens: pinhole
  hfov_deg: 85.0
  position_m: [18.0, -15.0, 6.5]
  look_at_m: [-3.0, 3.0, 0.0]
look:
  texture_seed: 29
grid_m: [-38.0, 26.0, -26.0, 38.0]
