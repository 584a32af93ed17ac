# A T-junction: no north leg. The east-west road has two 3.5 m lanes per direction and a 1 m
# painted median; the south leg one 3.25 m lane per direction. The camera is on a 10 m mast on
# the north side (where the T's top is), looking south-west over the junction.
format: roadside-site
version: 1
site_id: synthetic-t-junction
layout:
  kind: T
  missing_leg: N
  east_west: {lanes_per_direction: 2, lane_width_m: 3.5, median_m: 1.0}
  north_south: {lanes_per_direction: 1, lane_width_m: 3.25}
  curb_radius_m: 6.0
  crosswalk_m: [9.0, 12.0]
  stop_line_m: 13.0
camera:
  width: 640
  height: 480
  fps: 10.0
  lens: pinhole
  hfov_deg: 80.0
  position_m: [12.0, 14.0, 10.0]
  look_at_m: [-3.0, -5.0, 0.0]
look:
  texture_seed: 19
grid_m: [-36.0, 28.0, -42.0, 22.0]
