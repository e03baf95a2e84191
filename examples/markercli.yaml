# markercli.yaml: the project file. Put it in the folder you run markercli
# from (or pass --config FILE). It names the config files the commands use;
# without it, camera.yaml, markers.yaml, target.yaml, vehicle.yaml,
# mission.yaml and world.yaml in the current folder are used. Command-line
# flags override both. Paths are relative to this file.
# camera: your calibration; `markercli calibrate` writes ./camera.yaml, found
# without this line. sim_camera.yaml (written by `markercli init`) is the
# embedded simulator's camera: give it with --camera for frames the simulator
# rendered (`markercli sim --record`), never for a real camera's photos.
# camera: camera.yaml
markers: markers.yaml
target: target.yaml
vehicle: vehicle.yaml
world: world.yaml
# mission: mission.yaml
# MAVLink 2 signing for `markercli fly` (the vehicle's passphrase; the key is its SHA-256, as
# MAVProxy's `signing setup`). With it this file must be readable by you only (chmod 600);
# --signing-key FILE (a file holding the passphrase) does the same.
# signing_passphrase: your passphrase

# Per-command option defaults, by option name as in `markercli CMD --help`.
defaults:
  detect:
    json: false
  # calibrate:
  #   output: camera.yaml
  #   every: 10
