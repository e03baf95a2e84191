"""The MAVLink layer shared by the ground-station side (markercli) and the simulator (sim/).

- :mod:`markercli.mavlink.protocol`: the dialect (MAVLink 2, ardupilotmega), ArduCopter
  mode numbers, type masks, unit codecs, mission items, command builders and parsers,
  LANDING_TARGET, EKF / SYS_STATUS flags. Pure: no sockets, no import-time side effects.
- :mod:`markercli.mavlink.connections`: connection strings (one parser for ``sim`` and ``fly``)
  and opening a pymavlink connection that speaks MAVLink 2.
- :mod:`markercli.mavlink.tlog`, :mod:`~markercli.mavlink.commands`,
  :mod:`~markercli.mavlink.mission_transfer`: the jobs :class:`markercli.mavlink_link.VehicleLink` is made of.
"""
