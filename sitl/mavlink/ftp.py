"""MAVLink FTP (FILE_TRANSFER_PROTOCOL), answered at once: the vehicle serves no files.

Ground-control tools try FTP first (MAVProxy and QGroundControl fetch ``@PARAM/param.pck``,
QGroundControl the component metadata) and fall back to the parameter protocol when it
fails; an unanswered request costs them their FTP timeouts (seconds). So every request gets
its reply: ACK for ResetSessions and TerminateSession (there are no sessions), NAK
FileNotFound for the operations on a path, NAK InvalidSession for those on an open file,
NAK UnknownCommand for the rest. The reply carries the request's sequence number + 1, its
session and opcode (``req_opcode``), as the protocol asks.
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

if TYPE_CHECKING:
    from sitl.mavlink.endpoint import Endpoint
    from sitl.mavlink.services import Server

#: The payload header: seq_number, session, opcode, size, req_opcode, burst_complete,
#: padding, offset (little-endian), then up to 239 bytes of data.
HEADER = struct.Struct("<HBBBBBBI")
PAYLOAD_SIZE = 251
ACK, NAK = 128, 129
# opcodes
TERMINATE_SESSION, RESET_SESSIONS, LIST_DIRECTORY, OPEN_FILE_RO, READ_FILE = 1, 2, 3, 4, 5
CREATE_FILE, WRITE_FILE, REMOVE_FILE, CREATE_DIRECTORY, REMOVE_DIRECTORY = 6, 7, 8, 9, 10
OPEN_FILE_WO, TRUNCATE_FILE, RENAME, CALC_FILE_CRC32, BURST_READ_FILE = 11, 12, 13, 14, 15
LIST_DIRECTORY_WITH_TIME = 16
# NAK error codes
ERR_INVALID_SESSION, ERR_UNKNOWN_COMMAND, ERR_FILE_NOT_FOUND = 4, 7, 10

_ON_A_PATH = frozenset((LIST_DIRECTORY, OPEN_FILE_RO, CREATE_FILE, REMOVE_FILE,
                        CREATE_DIRECTORY, REMOVE_DIRECTORY, OPEN_FILE_WO, TRUNCATE_FILE, RENAME,
                        CALC_FILE_CRC32, LIST_DIRECTORY_WITH_TIME))
_ON_A_FILE = frozenset((READ_FILE, WRITE_FILE, BURST_READ_FILE))


def reply(payload: bytes) -> bytes | None:
    """The reply payload to a request ``payload`` (None for a reply or a short payload)."""
    if len(payload) < HEADER.size:
        return None
    seq, session, opcode, *_ = HEADER.unpack_from(payload)
    if opcode in (ACK, NAK):
        return None
    if opcode in (TERMINATE_SESSION, RESET_SESSIONS):
        kind, data = ACK, b""
    elif opcode in _ON_A_PATH:
        kind, data = NAK, bytes((ERR_FILE_NOT_FOUND,))
    elif opcode in _ON_A_FILE:
        kind, data = NAK, bytes((ERR_INVALID_SESSION,))
    else:
        kind, data = NAK, bytes((ERR_UNKNOWN_COMMAND,))
    head = HEADER.pack((seq + 1) & 0xFFFF, session, kind, len(data), opcode, 0, 0, 0)
    return (head + data).ljust(PAYLOAD_SIZE, b"\0")


class FtpService:
    """The FTP handler for a server (:class:`sitl.mavlink.services.Server`)."""

    def __init__(self, server: Server) -> None:
        self.server = server

    def handlers(self) -> dict:
        """Message type -> handler(ep, msg)."""
        return {"FILE_TRANSFER_PROTOCOL": self.on_ftp}

    def on_ftp(self, ep: Endpoint, msg) -> None:
        out = reply(bytes(msg.payload))
        if out is not None:
            self.server.send(ep, mavlink.MAVLink_file_transfer_protocol_message(
                0, msg.get_srcSystem(), msg.get_srcComponent(), list(out)))
