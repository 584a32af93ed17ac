# The paper's synthetic site (the bundled model's site, bags/sample): a perpendicular four-way,
# two 3.5 m lanes per direction on both roads, a lamppost camera 8 m up at the south-west corner.
# `synth --site synthetic-4way` renders exactly what plain `synth` renders (byte-identical).
format: roadside-site
version: 1
site_id: synthetic-4way
layout:
  kind: 4way
  skew_deg: 0.0
  east_west: {lanes_per_direction: 2, lane_width_m: 3.5, median_m: 0.0}
  north_south: {lanes_per_direction: 2, lane_width_m: 3.5, median_m: 0.0}
  curb_radius_m: 5.0
  verge_m: 1.2
  sidewalk_width_m: 2.0
  crosswalks: true
  crosswalk_m: [8.0, 11.0]
  stop_line_m: 12.0
camera:
  width: 640
  height: 480
  fps: 10.0
  lens: pinhole
  hfov_deg: 75.0
  position_m: [-16.0, -14.0, 8.0]
  look_at_m: [3.0, 3.0, 0.0]
  distortion: [-0.05, 0.01, 0.0, 0.0, 0.0]
look:
  texture_seed: 7
  props: true
grid_m: [-24.0, 40.0, -24.0, 40.0]
