# Detector node parameters (roadside_perception/ros/params.py: DetectorConfig; README
# "Topics and parameters"). `/**/detector` matches the node named `detector` in any namespace,
# so one file serves several cameras. Empty strings mean "resolve the default at start-up".
/**/detector:
  ros__parameters:
    mode: "one_stage"           # one_stage (ground-plane model) | two_stage (2-D + homography)
    model_path: ""              # "" -> models/default.pt (two_stage: models/coco_yolov5n.pt)
    calibration: ""             # "" -> <model>.calibration.yaml or calibration.yaml beside it
    ground_method: "ray_corrected"   # two_stage: ray_corrected | bottom_center
    imgsz: 0                    # two_stage: 2-D input size; 0 -> the checkpoint's (640)
    device: "cpu"               # torch device, e.g. "cuda:0"
    backend: "auto"             # auto (onnxruntime on CPU, torch on CUDA) | torch | onnxruntime
    num_threads: 0              # CPU inference threads; 0 -> CPUs available (max 4); cameras sharing a box: 1
    conf_threshold: 0.25        # detection score threshold [0, 1]
    nms_radius_m: 0.0           # centre-distance NMS radius (m); 0 -> detector default
    frame_id: "intersection"    # frame of every output (ground frame F)
    site_id: ""                 # "" -> the calibration's site_id
    sensor_id: ""               # "" -> <namespace>/detector
    qos_reliability: "best_effort"   # input QoS: best_effort | reliable
    qos_depth: 1                # input history depth (newest frame wins)
    publish_debug_image: false  # annotated input on debug_image
    marker_style: "line_strip"  # line_strip (footprints) | cube (boxes)
    marker_lifetime_s: 1.0      # 0 -> markers stay until deleted
    vehicle_height_m: 1.5       # cube marker height
    diagnostics_period_s: 1.0   # /diagnostics period
    expected_size: "calibration"     # frame size admission: calibration | any
    max_image_pixels: 16777216  # refuse frames whose header declares more pixels
    jpeg_strict: true           # refuse JPEGs libjpeg warns about (damaged data)
    reduced_decode: true        # one_stage: JPEGs >= 2x the model input decoded at 1/2, 1/4, 1/8
    executor: "single_threaded" # rclpy executor: single_threaded | events (experimental)
    log_throttle_s: 5.0         # min seconds between repeated bad-frame warnings
    latency_window: 300         # frames in the latency percentiles
    smoothing_lag_s: 0.0        # > 0: fixed-lag smoothed states on vehicle_states_smoothed, this late
    flow_prior_file: ""         # site flow prior JSON: loaded at start if present, saved at shutdown
    flow_prior_save_period_s: 300.0  # ... and saved this often (s) while running; 0: shutdown only
    clock_mismatch_s: 10.0      # latency not meaningful when image stamps and node clock differ more
