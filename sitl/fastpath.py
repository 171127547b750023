"""The lockstep station's standard datagram read in one compiled call (numba).

Every outer tick a lockstep station sends each vehicle one datagram: a
SET_POSITION_TARGET_LOCAL_NED and the time grant (COMMAND_LONG MAV_CMD_USER_1), unsigned
MAVLink 2 (docs/sitl.md "Lockstep protocol"). :func:`read_standard` recognises exactly that
datagram, checks both frames as :class:`sitl.mavframes.FrameReader` does (no unknown
incompatibility flags, CRC-16/MCRF4XX with the CRC extra, trailing-zero truncated payloads
padded, longer ones truncated), that both are addressed to us, and decodes the setpoint with
:func:`sitl.setpoints.decode_target`; in the usual frame, MAV_FRAME_LOCAL_NED, it also converts
it to ENU (:func:`sitl.setpoints.to_enu`) and applies the vehicle's offboard rule
(:func:`sitl.stretch.offboard_row`). :meth:`sitl.link.MavlinkServer.poll_one` then hands the
values to the same handlers the frames would reach through the general path. Anything
else (other or more frames, signing, a bad CRC, garbage, another target, another command, a
setpoint the decoder rejects) returns False and takes the general path, which reads, rejects
and reports it as before.
"""

from __future__ import annotations

import os

import numpy as np
from numba import njit

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 framing

from pymavlink.dialects.v20 import common as mavlink

from sitl.hotframes import read_frame
from sitl.setpoints import decode_target, to_enu
from sitl.stretch import offboard_row

_SP = mavlink.MAVLink_set_position_target_local_ned_message
_CMD = mavlink.MAVLink_command_long_message
_SP_ID, _SP_EXTRA, _SP_SIZE = _SP.id, _SP.crc_extra, _SP.unpacker.size
_CMD_ID, _CMD_EXTRA, _CMD_SIZE = _CMD.id, _CMD.crc_extra, _CMD.unpacker.size
_GRANT = mavlink.MAV_CMD_USER_1
LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED
#: Layout of ``out``: the decoded setpoint (:func:`sitl.setpoints.decode_target`; ENU in frame
#: LOCAL_NED, else NED), its coordinate frame, the grant's param1 .. param3, the sender
#: (system, component) of the grant, where the first frame ends in the datagram; in frame
#: LOCAL_NED the :func:`sitl.stretch.offboard_row` of the target (its row: ``row``).
O_TARGET, O_FRAME, O_PARAMS, O_GRANT_SRC, O_GRANT_COMP, O_SPLIT, O_KIND = 0, 11, 12, 15, 16, 17, 18
OUT_SIZE = 19


@njit(cache=True, error_model="numpy")
def read_standard(data: np.ndarray, sysid: int, out: np.ndarray, row: np.ndarray) -> bool:
    """Whether ``data`` is exactly the standard datagram (module docstring) for system
    ``sysid``, with an accepted setpoint; its values into ``out`` (layout ``O_*``), in frame
    LOCAL_NED the setpoint row of a whole target into ``row``."""
    sp, cmd = np.empty(_SP_SIZE, np.uint8), np.empty(_CMD_SIZE, np.uint8)
    split = read_frame(data, 0, _SP_ID, _SP_EXTRA, sp)
    if split < 0 or read_frame(data, split, _CMD_ID, _CMD_EXTRA, cmd) != data.shape[0]:
        return False
    # SET_POSITION_TARGET_LOCAL_NED on the wire: time_boot_ms, 11 floats, type_mask,
    # target_system, target_component, coordinate_frame
    if not (sp[50] == 0 or sp[50] == sysid) or sp[51] > 1:
        return False
    # COMMAND_LONG: param1 .. param7, command, target_system, target_component, confirmation
    if (cmd[28] | cmd[29] << 8) != _GRANT or not (cmd[30] == 0 or cmd[30] == sysid) \
            or cmd[31] > 1:
        return False
    vals = sp[4:48].copy().view(np.float32).astype(np.float64)
    if not decode_target(int(sp[48] | sp[49] << 8), vals, out[O_TARGET:O_TARGET + 11]):
        return False
    out[O_FRAME] = sp[52]
    if sp[52] == LOCAL_NED:
        to_enu(out[O_TARGET:O_TARGET + 11])
        out[O_KIND] = offboard_row(out[O_TARGET:O_TARGET + 11], row)
    out[O_PARAMS:O_PARAMS + 3] = cmd[0:12].copy().view(np.float32).astype(np.float64)
    out[O_GRANT_SRC], out[O_GRANT_COMP] = data[split + 5], data[split + 6]
    out[O_SPLIT] = split
    return True
