# markers.yaml: which markers to look for, and how big they are printed.
# Used by `detect`, `geolocate` and `fly`; `markercli gen` writes one beside
# every marker sheet it makes.

# An OpenCV ArUco dictionary (DICT_4X4_50 ... DICT_7X7_1000, DICT_ARUCO_ORIGINAL,
# DICT_ARUCO_MIP_36h12), an AprilTag 3 family (tag16h5, tag25h9, tag36h11,
# tagStandard41h12, tagStandard52h13, tagCircle21h7, tagCircle49h12,
# tagCustom48h12; any case, DICT_APRILTAG_36h11 = tag36h11), or the path of an
# OpenCV dictionary file (.yml), relative to this file. AprilTag families read
# the official AprilRobotics images the right way round (corner 0 = the
# official image's top-left; see docs/conventions.md).
dictionary: DICT_6X6_250

# Side of the black square of every marker, in metres (measure the print!).
# AprilTag: the library's tag_size, the square the detector finds; for
# Standard/Circle/Custom tags that is the inner edge of the black ring, not the
# printed outline. Without size_m, detect reports ids and corners but no
# distance or pose (and fly refuses to start).
# 0.4 m is the marker of the example world.yaml, which `markercli fly` flies to.
size_m: 0.4

# Per-id sizes that differ from size_m (id: metres).
sizes_m:
  23: 0.5

# The id(s) a mission flies to. Empty: any marker of the dictionary.
target_ids: [7]

# The markers lie flat (on the ground or level tops). With the vehicle's
# attitude known (geolocate, fly) the pose that faces up is taken; false
# (markers on walls or stands), or no attitude (detect): the better-fitting pose.
on_ground: true

# How to find them (all optional).
detector:
  # auto: the AprilTag 3 library for AprilTag families, OpenCV for the rest;
  # opencv (also reads tag16h5/25h9/36h10/36h11); apriltag. CLI: --detector.
  backend: auto
  # default; small (far or small markers: OpenCV smaller markers and more
  # error correction, AprilTag more decode sharpening); fast (AprilTag:
  # quad_decimate 2). CLI: --preset.
  preset: default
  # The smallest marker, in pixels across, a frame must be searched for. From 20 px, frames
  # are searched for candidates at half scale and each candidate again at full resolution:
  # the same markers and corners as the full search, a 1080p frame with no marker about 4x
  # cheaper (bench/search_frames.py). Unset: full resolution. `fly` derives it from size_m,
  # the search altitude and the camera (printed as "search: markers down to N px across").
  # ArUco dictionaries and tag16h5/25h9/36h10/36h11; no effect on the other families.
  # min_marker_side_px: 20
  # explicit values override the preset's (bench/real_photos.py measures them)
  opencv: {}
  #   adaptive_thresh_win_size_min: 3
  #   adaptive_thresh_win_size_max: 23
  #   adaptive_thresh_win_size_step: 10
  #   min_marker_perimeter_rate: 0.03   # of the image's larger side
  #   error_correction_rate: 0.6
  #   corner_refinement: subpix         # subpix | contour | apriltag | none
  apriltag: {}
  #   quad_decimate: 1.0                # 2.0 is 4x faster but misses small tags
  #   quad_sigma: 0.0                   # Gaussian blur before finding quads (0.8 for noisy images)
  #   refine_edges: true
  #   decode_sharpening: 0.25
  #   nthreads: 1
  #   max_hamming: 2                    # bit errors corrected (1 for the big Standard52/Circle49/Custom48 tables)
  #   min_white_black_diff: 5           # grey levels between a quad's inside and outside (lower: faint prints)
  #   min_white_black_diff: 5           # grey levels between a quad's inside and outside (lower: faint prints)

# Boards give one pooled pose for many markers (optional; OpenCV detector).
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
