# duckietown/lib-dt-apriltags test/test_files/test_info.yaml, multiple_tags_test (images rectified: no distortion)
image_width: 640
image_height: 480
camera_name: multiple_tags_test
camera_matrix:
  rows: 3
  cols: 3
  data: [338.563277422543, 0.0, 336.45495347495824, 0.0, 338.939280638548, 230.486982216255,
    0.0, 0.0, 1.0]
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
  data: [338.563277422543, 0.0, 336.45495347495824, 0.0, 0.0, 338.939280638548, 230.486982216255,
    0.0, 0.0, 0.0, 1.0, 0.0]
