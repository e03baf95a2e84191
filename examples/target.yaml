# target.yaml: the calibration pattern for `markercli calibrate`.
# `markercli gen chessboard|charuco` writes one beside the board it makes;
# this one describes the board `markercli gen chessboard` makes by default.
target:
  # chessboard: cols x rows count the INNER corners (where four squares meet),
  # as OpenCV does: a board of 10 x 7 squares has 9 x 6 inner corners.
  kind: chessboard
  cols: 9
  rows: 6
  square_size_m: 0.020
# A ChArUco board instead (views may show only part of it), as
# `markercli gen charuco` makes it by default:
# target:
#   kind: charuco
#   squares_x: 5            # squares, not corners
#   squares_y: 7
#   square_size_m: 0.035
#   marker_size_m: 0.026
#   dictionary: DICT_5X5_100
