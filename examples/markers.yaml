# markers.yaml: which markers to look for, and how big they are printed.
# Used by `detect`, `geolocate` and `fly`; `markercli gen` writes one beside
# every marker sheet it makes.

# An OpenCV dictionary name (DICT_4X4_50 ... DICT_7X7_1000, DICT_ARUCO_ORIGINAL,
# DICT_ARUCO_MIP_36h12, DICT_APRILTAG_16h5/25h9/36h10/36h11), or the path of an
# OpenCV dictionary file (.yml), relative to this file.
dictionary: DICT_6X6_250

# Side of the black square of every marker, in metres (measure the print!).
# 0.4 m is the marker of the example world.yaml, which `markercli fly` flies to.
size_m: 0.4

# Per-id sizes that differ from size_m (id: metres).
sizes_m:
  23: 0.5

# The id(s) a mission flies to. Empty: any marker of the dictionary.
target_ids: [7]

# Boards give one pooled pose for many markers (optional).
# boards:
#   - kind: grid            # cv2.aruco.GridBoard
#     markers_x: 5
#     markers_y: 7
#     marker_size_m: 0.04
#     separation_m: 0.01
#     first_id: 0
#   - kind: charuco         # cv2.aruco.CharucoBoard
#     squares_x: 5
#     squares_y: 7
#     square_size_m: 0.04
#     marker_size_m: 0.02
boards: []
