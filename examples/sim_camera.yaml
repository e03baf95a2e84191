# sim_camera.yaml: camera intrinsics in the ROS camera_info layout.
# Files written by ROS camera_calibration load unchanged; OpenCV FileStorage
# calibrations (camera_matrix / distortion_coefficients as !!opencv-matrix)
# are read too. `markercli calibrate` writes this layout.
#
# This one is the embedded simulator's camera (the thesis's Gazebo camera), so
# it is not called camera.yaml: detect and geolocate would take a ./camera.yaml
# for your own camera's calibration. For your camera run `markercli calibrate`.
# The simulator's camera:
# 640 x 480 pixels, 60 degrees horizontal field of view, no distortion, so
# fx = fy = 320 / tan(30 deg) = 554.256 px. Pixel origin: centre of the
# top-left pixel (OpenCV), so the principal point is ((w-1)/2, (h-1)/2).
image_width: 640
image_height: 480
camera_name: sim_down
camera_matrix:
  rows: 3
  cols: 3
  data: [554.2562584220408, 0.0, 319.5, 0.0, 554.2562584220408, 239.5, 0.0, 0.0, 1.0]
# plumb_bob: k1 k2 p1 p2 k3 (OpenCV order); rational_polynomial: 8 coefficients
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
  data: [554.2562584220408, 0.0, 319.5, 0.0, 0.0, 554.2562584220408, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]
