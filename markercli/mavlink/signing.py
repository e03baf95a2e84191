"""MAVLink 2 message signing: the secret key, and pymavlink's signing on a connection.

The key is 32 bytes: the SHA-256 of a passphrase, as MAVProxy's ``signing setup PASSPHRASE``
makes it (so a vehicle set up from MAVProxy or Mission Planner with the same passphrase accepts
fly). A key file holds the passphrase (its first line); it must be readable by its owner only.

An ArduPilot vehicle with a key signs what it sends and drops unsigned or wrongly signed messages,
except RADIO_STATUS and RADIO (GCS_Signing.cpp, accept_unsigned_callback). fly accepts an unsigned
or wrongly signed HEARTBEAT too, only to say what is wrong (:func:`heartbeat_signature`): the link
never takes such a vehicle as its target.
"""

from __future__ import annotations

import hashlib
import os
import stat
from pathlib import Path

from markercli.errors import InputError
from markercli.mavlink.protocol import mavlink

M = mavlink

#: accepted without a valid signature: what SiK radios inject (ArduPilot's accept list), and HEARTBEAT
#: so that a signing problem is reported as one and not as "no vehicle"
UNSIGNED_OK = frozenset({M.MAVLINK_MSG_ID_RADIO_STATUS, M.MAVLINK_MSG_ID_RADIO, M.MAVLINK_MSG_ID_HEARTBEAT})


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte secret key: SHA-256 of the passphrase's UTF-8 bytes (MAVProxy's passphrase_to_key)."""
    if not passphrase:
        raise InputError("the signing passphrase is empty")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def check_private(path: Path, what: str) -> None:
    """InputError unless `path` is readable by its owner only (no group or other permission bits)."""
    try:
        mode = path.stat().st_mode
    except OSError as exc:
        raise InputError(f"{path}: cannot read the {what} ({exc.strerror})") from None
    if os.name == "posix" and mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise InputError(f"{path}: the {what} is readable by others (mode {stat.S_IMODE(mode):04o}): "
                         f"chmod 600 {path}")


#: the largest signing key file read, bytes: a passphrase is one line; a bigger file is not a key file
#: (and is refused before it is read, not read into memory)
MAX_KEY_FILE_BYTES = 4096


def _check_key_file(p: Path) -> None:
    """InputError unless `p` is a regular file (a named pipe would block the read forever, a device never
    ends) of at most :data:`MAX_KEY_FILE_BYTES`. Looks only at its metadata."""
    from markercli.config.base import special_kind

    try:
        st = p.stat()
    except OSError as exc:
        raise InputError(f"{p}: cannot read the signing key file ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{p}: not a regular file ({special_kind(st.st_mode)}), expected the signing key "
                         "file (the passphrase on its first line)")
    if st.st_size > MAX_KEY_FILE_BYTES:
        raise InputError(f"{p}: {st.st_size:,} bytes is too large for a signing key file (at most "
                         f"{MAX_KEY_FILE_BYTES:,}: the passphrase on its first line)")


def load_key_file(path: str | Path) -> bytes:
    """The key from a passphrase file (first line, surrounding white space removed); InputError when the
    file is missing, not a small regular file, empty or readable by group or others."""
    p = Path(path)
    _check_key_file(p)  # before check_private: a device is said as such, not "chmod 600 /dev/zero"
    check_private(p, "signing key file")
    try:
        with open(p, "rb") as f:
            text = f.read(MAX_KEY_FILE_BYTES + 1).decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: cannot read the signing key file ({exc})") from None
    lines = text.strip().splitlines()
    if not lines or not lines[0].strip():
        raise InputError(f"{p}: the signing key file is empty (it holds the passphrase on its first line)")
    return key_from_passphrase(lines[0].strip())


def enable(conn, key: bytes, link_id: int = 0) -> None:
    """Sign everything `conn` sends with `key`; accept received messages only when signed with it
    (except :data:`UNSIGNED_OK`)."""
    conn.setup_signing(key, sign_outgoing=True, link_id=link_id,
                       allow_unsigned_callback=lambda mav, msg_id: msg_id in UNSIGNED_OK)


def is_signed(msg) -> bool:
    """The message carries a signature (good or bad)."""
    header = getattr(msg, "_header", None)
    return header is not None and bool(header.incompat_flags & M.MAVLINK_IFLAG_SIGNED)


def heartbeat_signature(msg, have_key: bool) -> str | None:
    """None when a received message is acceptable, else why not, as the end of a sentence that begins
    "vehicle N": signed with another key, or not signed although fly signs (with `have_key`).
    Without a key any message is taken."""
    if not have_key:
        return None
    if getattr(msg, "_signed", False):
        return None
    if is_signed(msg):
        return ("ignores fly: its HEARTBEATs are signed with another key than fly's (--signing-key or "
                "signing_passphrase), so it drops fly's messages as fly drops its")
    return ("does not sign its messages although fly signs: signing is not set up on it (MAVProxy: signing "
            "setup PASSPHRASE), or fly needs no --signing-key")
