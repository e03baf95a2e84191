# study.yaml: a Monte Carlo study of the mission for `markercli sweep study.yaml --out DIR`.
#
# Base scenario: world / mission / vehicle each default to the shipped example
# (the thesis scenario); give a file name (relative to this file), or a mapping
# of changes to the shipped example, e.g.  world: {gps_noise_m: 0.5}.
# camera: the calibration the detector uses (default: the simulator's own camera).
#
# vary: one entry per parameter, exactly one of
#   grid: [v1, v2, ...]      every value, for every random draw (multiplies the runs)
#   uniform: [low, high]     a random draw per run  (optional min:/max: clip the draws)
#   normal: [mean, std]      a random draw per run  (optional min:/max: clip the draws)
#   choice: [v1, v2, ...]    a random pick per run
# Paths: marker.F = the world's first marker, mission.F = mission fields,
# vehicle.F = vehicle fields, anything else = a world field (wind.speed_mps,
# wind.from_deg, wind.gust_mps, gps_noise_m, camera_distortion.0, sim.boot_s ...).
#
# runs random draws x the grid = 8 x 2 = 16 runs. Each draw's seed comes from
# `seed` and the draw's number: the same study always flies the same 16 missions.
runs: 8
seed: 7
vary:
  marker.north_m: {uniform: [-3.6, -2.4]}
  marker.east_m: {uniform: [4.6, 5.4]}
  wind.speed_mps: {choice: [0.0, 2.0]}
  mission.altitude_m: {grid: [4.0, 5.0]}
