# mission.yaml: the search-and-approach mission of `markercli fly`.
# Defaults are the thesis's proof-of-concept (ch. 5). Lengths metres, angles
# degrees, times in vehicle seconds (the simulator's clock when sped up).

altitude_m: 4.0             # search altitude above home (take-off height)
#   altitude_m: auto          # or: as high as the smallest wanted marker allows (markers.yaml sizes):
                            # the highest altitude (0.1 m steps) at which it is still 20 px across,
                            # the detector's guaranteed size, anywhere in the view at up to 15 deg
                            # of tilt and 1 m higher (the margin); within min_altitude_m ..
                            # max_altitude_m, refused if too small even at min_altitude_m. The
                            # lawnmower's line spacing follows; fly prints the altitude and why
pattern: square             # square: the thesis's 5 waypoints around home | lawnmower: sweep `area`
square_side_m: 8.0          # side of the search square, centred on home
area:                       # lawnmower area, metres north/east of home
  north_min_m: -10.0
  north_max_m: 10.0
  east_min_m: -10.0
  east_max_m: 10.0
footprint_overlap: 0.3      # lawnmower line spacing = camera footprint x (1 - overlap)
speed_mps: 2.0              # horizontal speed of the search (a DO_CHANGE_SPEED item in the uploaded mission)

# Detection: a target counts once it is seen in confirm_frames consecutive
# frames whose geolocations agree within gate_m (and only wanted ids, from markers.yaml).
confirm_frames: 3
gate_m: 1.0
lost_frames: 10             # this many frames without the target during the approach = lost

# Approach: closed loop on the camera until the marker is within tolerance_m
# horizontally, then turn to the marker's +X within yaw_tolerance_deg, then
# descend to final_altitude_m (thesis: half the search altitude) keeping it centred.
tolerance_m: 0.10
yaw_tolerance_deg: 3.0
final_altitude_m: 2.0
max_step_m: 3.0             # longest single body-frame correction
land: false                 # true: land on the marker with LANDING_TARGET (same as --land)

# Safety. A safe action is one of:
#   hold   - BRAKE, then GUIDED holding the point where the vehicle stopped; needs no pilot
#   rtl    - return to launch and land there
#   land   - land where it is
#   loiter - LOITER: follows the RC throttle stick, so a copter without RC DESCENDS
#            (fly warns when it is chosen and no RC is seen)
link_timeout_s: 3.0         # no message from the vehicle for this long = link lost
failsafe: hold              # safe action when a lost link comes back (rtl if it was returning)
on_interrupt: hold          # safe action on Ctrl-C / SIGTERM
on_abort: hold              # safe action when the mission aborts (a refused command, an error)
max_distance_m: 100.0       # never command a target farther than this from home (the search must fit)
min_altitude_m: 1.0         # ... or lower than this above home
max_altitude_m: 120.0       # ... or higher than this above home (altitude_m must not be above it; caps auto)

# Longest time each state may take; over it the mission returns to launch (RTL),
# as it does when the search ends without the marker.
timeouts:
  connect_s: 60
  takeoff_s: 60
  search_s: 300
  approach_gps_s: 60
  approach_visual_s: 90
  align_s: 30
  descend_s: 60
  land_s: 90
  reacquire_s: 30
  rtl_s: 120
