# choriginal.jpg: OpenCV tutorial ChArUco board 5x7, square 0.04 m, marker 0.02 m
dictionary: DICT_6X6_250
size_m: 0.02
boards:
  - kind: charuco
    name: tutorial_charuco
    squares_x: 5
    squares_y: 7
    square_size_m: 0.04
    marker_size_m: 0.02
