format: roadside-calibration
version: 1
site_id: synthetic-4way
frame_id: intersection
camera:
  model: pinhole
  width: 640
  height: 480
  K:
  - [417.0321193091858, 0.0, 319.5]
  - [0.0, 417.0321193091858, 239.5]
  - [0.0, 0.0, 1.0]
  dist: [-0.05, 0.01, 0.0, 0.0, 0.0]
pose:
  position_m: [-16.0, -14.0, 8.0]
  R_world_cam:
  - [0.6667948594698258, -0.22311964164603895, 0.7110571291368637]
  - [-0.7452413135250993, -0.19963336357803488, 0.6362090102803518]
  - [0.0, -0.9541300465126665, -0.2993924754260479]
top_view:
  m_per_px: 0.05
  rotation_rad: 0.0
  origin_px: [799.5, 799.5]
control_points:
- pixel: [324.422, 215.504]
  top_view_px: [959.5, 660.5]
- pixel: [598.151, 405.283]
  top_view_px: [729.5, 1069.5]
- pixel: [18.024, 334.655]
  top_view_px: [529.5, 729.5]
- pixel: [241.242, 438.466]
  top_view_px: [579.5, 936.5]
- pixel: [519.414, 242.245]
  top_view_px: [1019.5, 936.5]
- pixel: [145.017, 230.545]
  top_view_px: [729.5, 529.5]
- pixel: [373.069, 382.78]
  top_view_px: [662.5, 959.5]
- pixel: [88.673, 426.677]
  top_view_px: [529.5, 869.5]
- pixel: [466.224, 429.588]
  top_view_px: [662.5, 1019.5]
- pixel: [612.193, 286.711]
  top_view_px: [934.5, 1049.5]
- pixel: [425.63, 220.511]
  top_view_px: [1039.5, 793.5]
- pixel: [226.983, 212.432]
  top_view_px: [869.5, 529.5]
fit:
  ransac_reproj_threshold_px: 3.0
fov:
  max_range_m: 80.0
grid:
  x_min_m: -24.0
  x_max_m: 40.0
  y_min_m: -24.0
  y_max_m: 40.0
