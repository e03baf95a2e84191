# world.yaml: the embedded simulator's world (`markercli sim`, `markercli fly`).
# This is the thesis's proof-of-concept scenario (ch. 5): take off at home,
# fly a square of side 8 m around it at 4 m, marker lying off the square near
# waypoint 2.

# Home: where the vehicle boots and takes off (WGS84 degrees, metres AMSL).
home:
  lat_deg: -35.363261
  lon_deg: 149.165230
  alt_m: 584.0
  heading_deg: 0.0          # initial heading, clockwise from north

# Markers on the ground, placed in metres north/east of home. yaw_deg is the
# direction of the marker's +X axis (its printed right), clockwise from north.
# on_box_m: height of a box the marker lies on (thesis: a 0.2 m box); its top is
# as wide as the printed sheet (marker + white border). 0 = on the ground.
# Relative to the search square (corners at +/-4 m N/E of home; markercli's
# square plan flies WP1 (4, 4), WP2 (-4, 4), WP3 (-4, -4), WP4 (4, -4), WP5 = WP1):
# marker 7 lies 1 m outside the east edge (E = +4), 1 m north of WP2, as in the
# thesis's Fig. 5.1, where the drone finds it as it reaches waypoint 2. From
# 4 m the camera sees about 4.6 m x 3.5 m of ground (60 deg x 47 deg), so the
# marker comes into view on the leg from WP1 to WP2.
markers:
  - id: 7
    dictionary: DICT_6X6_250
    size_m: 0.4
    north_m: -3.0
    east_m: 5.0
    yaw_deg: 30.0
    on_box_m: 0.2

# Boxes that are not markers (north_m, east_m, size_m [x, y, z], yaw_deg, color_rgb).
distractors:
  - north_m: -6.0
    east_m: 5.0
    size_m: [2.0, 1.0, 1.5]
    yaw_deg: 20.0
    color_rgb: [0.7, 0.3, 0.2]

# Wind where the vehicle flies (ArduPilot SITL's SIM_WIND_SPD / SIM_WIND_DIR) plus
# gusts: the low-altitude Dryden model in first-order form (sim/wind.py), correlated
# over L / airspeed (L about 30 m at 4 m height: a gust lasts ~6 s in 5 m/s of wind).
wind:
  speed_mps: 0.0            # mean wind speed
  from_deg: 0.0             # the direction it blows FROM, clockwise from north
  gust_mps: 0.0             # standard deviation of the horizontal gust (~ speed / 5 to / 3 near the ground)
  gust_tau_s: null          # a fixed gust correlation time (s) instead of the Dryden L / airspeed

# The GNSS receiver, like a u-blox M8/M9 with open sky (sim/sensors.py): a bias that
# drifts slowly (first-order Gauss-Markov, as in PX4's SITL GPS model) plus jitter on
# each fix, at ArduPilot SITL's SIM_GPS1_HZ and SIM_GPS1_LAG_MS. GPS_RAW_INT reports
# the raw fix; GLOBAL_POSITION_INT / LOCAL_POSITION_NED the EKF's estimate, which
# follows the bias and smooths the jitter (and is not late), as ArduCopter's EKF3 does.
# All zero = a perfect receiver. (Older files: gps_noise_m: S = drift_m S, 30 s, no lag.)
gps:
  drift_m: 0.5              # bias standard deviation per horizontal axis (m)
  drift_tau_s: 60.0         # bias correlation time (s)
  noise_m: 0.05             # white noise of one fix per axis (m)
  rate_hz: 5.0              # fixes per second (SIM_GPS1_HZ)
  lag_s: 0.1                # age of a fix when it is output (SIM_GPS1_LAG_MS)
  h_acc_m: 0.8              # horizontal accuracy the receiver reports (GPS_RAW_INT h_acc)
seed: 1                     # every random number of the simulator comes from this

ground_texture: grass       # grass | checker | plain
renderer: fast              # fast: exact planar warp (ms/frame); tiny: PyBullet TinyRenderer

# The gimbal camera (its mount comes from vehicle.yaml): the thesis's
# 640 x 480 at 60 degrees horizontal FOV, 10 frames per second.
camera_width: 640
camera_height: 480
camera_hfov_deg: 60.0
camera_rate_hz: 10.0
camera_latency_s: 0.07      # frames arrive this long after capture (time_s = capture time)
camera_distortion: [0.0, 0.0, 0.0, 0.0, 0.0]   # k1 k2 p1 p2 k3 applied to frames
