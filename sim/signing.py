"""MAVLink 2 signing on the simulated vehicle, as ArduPilot does it (GCS_Signing.cpp).

With a key (world.yaml ``sim.signing_passphrase`` or ``sim.signing_key_file``): every message
sent is signed; a received message is taken only when signed with that key and with a timestamp
newer than the last one of its stream, except RADIO_STATUS and RADIO (ArduPilot's
accept_unsigned_callback list; its USB port, channel 0, is not modelled). Anything else is
dropped without an answer, so a client without the key or with another one sees HEARTBEATs and
telemetry but never a COMMAND_ACK.
"""

from __future__ import annotations

import time

from markercli.mavlink.protocol import mavlink

M = mavlink

#: ArduPilot accepts these unsigned (GCS_Signing.cpp accept_list)
ACCEPT_UNSIGNED = frozenset({M.MAVLINK_MSG_ID_RADIO_STATUS, M.MAVLINK_MSG_ID_RADIO})
#: signing timestamps count 10 us units since 2015-01-01 (MAVLink 2 signing spec)
_EPOCH_2015 = 1420070400


def require(mav, parser, key: bytes | None) -> None:
    """Sign what `mav` sends and check what `parser` receives with `key` (None: no signing).
    Both share one signing state, as a channel of ArduPilot does."""
    if key is None:
        return
    s = mav.signing
    s.secret_key = key
    s.sign_outgoing = True
    s.link_id = 0
    s.timestamp = int(max(time.time() - _EPOCH_2015, 0) * 100_000)
    s.allow_unsigned_callback = lambda _mav, msg_id: msg_id in ACCEPT_UNSIGNED
    parser.signing = s
