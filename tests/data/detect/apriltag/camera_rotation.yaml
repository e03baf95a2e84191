# duckietown/lib-dt-apriltags test/test_files/test_info.yaml, rotation_test (images rectified: no distortion)
image_width: 1056
image_height: 792
camera_name: rotation_test
camera_matrix:
  rows: 3
  cols: 3
  data: [329.8729619143081, 0.0, 528.0, 0.0, 332.94611303946357, 396.0, 0.0, 0.0,
    1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.0, 0.0, 0.0, 0.0, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [329.8729619143081, 0.0, 528.0, 0.0, 0.0, 332.94611303946357, 396.0, 0.0,
    0.0, 0.0, 1.0, 0.0]
