# OpenCV's calibration from img_00..03.jpg (tutorial_camera_charuco.yml), 640x480 (used with choriginal.jpg)
image_width: 640
image_height: 480
camera_name: tutorial_charuco
camera_matrix:
  rows: 3
  cols: 3
  data: [452.5107221963767, 0.0, 317.70297317353277, 0.0, 456.7670793514689, 277.75155919135995,
    0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.12136925618707872, -1.085466472256068, 0.0001178684379666846, -0.0004624068604648551,
    2.954258940681008]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [452.5107221963767, 0.0, 317.70297317353277, 0.0, 0.0, 456.7670793514689,
    277.75155919135995, 0.0, 0.0, 0.0, 1.0, 0.0]
