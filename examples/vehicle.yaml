# vehicle.yaml: how the camera sits on the vehicle.
# Body frame: FRD (x forward, y right, z down), as MAVLink uses it.
name: quadcopter

# Camera mount as gimbal angles in degrees, relative to the body:
# pitch_deg 0 looks forward; -90 looks straight down with the image top toward
# the nose (the thesis's camera, eq. 4.3.2). yaw_deg turns it to the right,
# roll_deg turns it about its optical axis.
mount:
  pitch_deg: -90
  yaw_deg: 0
  roll_deg: 0

# ...or give the rotation itself, camera frame (OpenCV: x right, y down,
# z forward) into body FRD; the same down-looking mount is:
# R_body_cam:
#   - [0, -1, 0]
#   - [1,  0, 0]
#   - [0,  0, 1]

# Camera position in the body frame [forward, right, down], metres.
camera_offset_frd_m: [0.0, 0.0, 0.0]
