# OpenCV's ArUco tutorial camera (tutorial_camera_params.yml), 640x480 (used with singlemarkersoriginal.jpg, gboriginal.jpg)
image_width: 640
image_height: 480
camera_name: tutorial
camera_matrix:
  rows: 3
  cols: 3
  data: [628.158, 0.0, 324.099, 0.0, 628.156, 260.908, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.0995485, -0.206384, 0.00754589, 0.00336531, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [628.158, 0.0, 324.099, 0.0, 0.0, 628.156, 260.908, 0.0, 0.0, 0.0, 1.0, 0.0]
