"""The lockstep station's standard datagram in compiled code (numba): read it
(:func:`read_standard`) and, while the vehicle flies steadily, serve it whole
(:func:`serve_standard`, the steady-grant kernel).

Every outer tick a lockstep station sends each vehicle one datagram: a
SET_POSITION_TARGET_LOCAL_NED and the time grant (COMMAND_LONG MAV_CMD_USER_1), unsigned
MAVLink 2 (docs/sitl.md "Lockstep protocol"). :func:`read_standard` recognises exactly that
datagram, checks both frames as :class:`sitl.mavlink.reader.FrameReader` does (no unknown
incompatibility flags, CRC-16/MCRF4XX with the CRC extra, trailing-zero truncated payloads
padded, longer ones truncated), that both are addressed to us, and decodes the setpoint with
:func:`sitl.mavlink.setpoints.decode_target`; in the usual frame, MAV_FRAME_LOCAL_NED, it also
converts
it to ENU (:func:`sitl.mavlink.setpoints.to_enu`). Anything else (other or more frames, signing, a
bad
CRC, garbage, another target, another command, a setpoint the decoder rejects) is not the
standard datagram and takes the general path, which reads, rejects and reports it as before.

:func:`serve_standard` does, for the standard datagram of a vehicle in the steady regime,
everything :meth:`sitl.mavlink.server.MavlinkServer.poll_one` does with it, in the same order and
with
the same bits: the setpoint (:func:`sitl.vehicle.kernels.store_offboard`), the grant's checks and
ticks (:func:`sitl.mavlink.commands.grant_ticks`, :func:`sitl.mavlink.stretches.run_stretches`),
the telemetry
that fell due and the ACK framed into one datagram per link (:data:`WIRE_BYTES`), the tlog
records of what was received and sent. Where it cannot go on it declines before changing
anything, or stops at a point the Python path resumes from (:data:`PARTIAL`).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as mavlink

from sitl.mavlink import libc
from sitl.mavlink.commands import grant_ticks
from sitl.mavlink.constants import CMD_LOCKSTEP_GRANT, MAX_DATAGRAM, TICKS_MASK
from sitl.mavlink.framing import ACK_SIZE, CRC_SIZE, HEADER_SIZE, frame_ack
from sitl.mavlink.scan import FRAME, OK, payload, scan, table
from sitl.mavlink.setpoints import decode_target, to_enu
from sitl.mavlink.stretches import (
    DONE,
    I_COMP,
    I_END,
    I_IDLE_END,
    I_SEQ,
    I_SYS,
    I_TICK,
    I_WRITE_ROW,
    R_COUNT,
    R_ENDS,
    R_LINK,
    R_START,
    R_STOP,
    R_TICK,
    REC_SIZE,
    run_stretches,
)
from sitl.vehicle.kernels import (
    OB_REF_VEL,
    OB_ROW,
    ROW_FULL,
    offboard_row,
    row_ref_vel,
    store_offboard,
)

_SP = mavlink.MAVLink_set_position_target_local_ned_message
_CMD = mavlink.MAVLink_command_long_message
_SP_ID, _SP_EXTRA, _SP_SIZE = _SP.id, _SP.crc_extra, _SP.unpacker.size
_CMD_ID, _CMD_EXTRA, _CMD_SIZE = _CMD.id, _CMD.crc_extra, _CMD.unpacker.size
LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED
_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
_ACK_FRAME = HEADER_SIZE + ACK_SIZE + CRC_SIZE  # bytes of a COMMAND_ACK frame, at most
#: Layout of ``out``: the decoded setpoint (:func:`sitl.mavlink.setpoints.decode_target`; ENU in
#: frame
#: LOCAL_NED, else NED), its coordinate frame, the grant's param1 .. param3, the sender
#: (system, component) of the grant, where the first frame ends in the datagram.
O_TARGET, O_FRAME, O_PARAMS, O_GRANT_SRC, O_GRANT_COMP, O_SPLIT = 0, 11, 12, 15, 16, 17
OUT_SIZE = 18
#: What :func:`serve_standard` returns: not the standard datagram (the general path reads
#: it); standard (values in ``std``) but not for this kernel (nothing changed: the Python
#: path handles it); served up to a point the Python path goes on from (``res``); served.
NOT_STANDARD, DECLINED, PARTIAL, SERVED = 0, 1, 2, 3
#: ``res`` of :func:`serve_standard`: the tick count before, reached; the tick the grant ends
#: at; the records of :func:`sitl.mavlink.stretches.run_stretches` and its status; bytes in
#: ``wire`` and
#: ``tlog`` and the frames in ``wire`` per link (API, GCS); whether ``api_last`` changed.
(S_T0, S_TICK, S_END, S_RECORDS, S_STATUS, S_WIRE, S_TLOG, S_FRAMES,
 S_API_SENT) = 0, 1, 2, 3, 4, 5, 7, 9, 11
RES_SIZE = 12
#: The largest datagram a link sends (sitl.mavlink.endpoint.MAX_DATAGRAM), and the bytes of a link's
#: tlog records of one call (stamps, received frames, sent frames).
WIRE_BYTES = MAX_DATAGRAM
TLOG_BYTES = 4096
#: ``ip`` entries :func:`serve_standard` reads beyond
#: :func:`sitl.mavlink.stretches.run_stretches`'s:
#: our system id, write tlog records (0/1), the tlog stamp epoch [us].
I_SYSID, I_LOG, I_EPOCH = 0, 1, 2
KP_SIZE = 3


#: The ids :func:`read_standard` decodes: :func:`sitl.mavlink.scan.scan`'s table.
STANDARD = table((_SP_ID, _CMD_ID))


@njit(cache=True, error_model="numpy")
def read_standard(data: np.ndarray, sysid: int, out: np.ndarray) -> bool:
    """Whether ``data`` is exactly the standard datagram (module docstring) for system
    ``sysid``, with an accepted setpoint; its values into ``out`` (layout ``O_*``)."""
    frames = np.empty(3, FRAME)
    if scan(data, STANDARD, frames) != 2:
        return False
    f_sp, f_cmd = frames[0], frames[1]
    if f_sp.status != OK or f_sp.id != _SP_ID or f_cmd.status != OK or f_cmd.id != _CMD_ID:
        return False
    sp, cmd = np.empty(_SP_SIZE, np.uint8), np.empty(_CMD_SIZE, np.uint8)
    payload(data, f_sp, sp)
    payload(data, f_cmd, cmd)
    # SET_POSITION_TARGET_LOCAL_NED on the wire: time_boot_ms, 11 floats, type_mask,
    # target_system, target_component, coordinate_frame
    if not (sp[50] == 0 or sp[50] == sysid) or sp[51] > 1:
        return False
    # COMMAND_LONG: param1 .. param7, command, target_system, target_component, confirmation
    if (cmd[28] | cmd[29] << 8) != CMD_LOCKSTEP_GRANT or not (cmd[30] == 0 or cmd[30] == sysid) \
            or cmd[31] > 1:
        return False
    vals = sp[4:48].copy().view(np.float32).astype(np.float64)
    if not decode_target(int(sp[48] | sp[49] << 8), vals, out[O_TARGET:O_TARGET + 11]):
        return False
    out[O_FRAME] = sp[52]
    if sp[52] == LOCAL_NED:
        to_enu(out[O_TARGET:O_TARGET + 11])
    out[O_PARAMS:O_PARAMS + 3] = cmd[0:12].copy().view(np.float32).astype(np.float64)
    out[O_GRANT_SRC], out[O_GRANT_COMP] = f_cmd.src, f_cmd.comp
    out[O_SPLIT] = f_cmd.start
    return True


@njit(cache=True, error_model="numpy", inline="always")
def _log(tlog: np.ndarray, pos: int, stamp_us: int, frame: np.ndarray) -> int:
    """A tlog record (``Endpoint.log``: 8-byte big-endian stamp [us], the frame) at
    ``tlog[pos:]``; the position after it."""
    for k in range(8):
        tlog[pos + k] = (stamp_us >> (8 * (7 - k))) & 0xFF
    n = frame.shape[0]
    tlog[pos + 8:pos + 8 + n] = frame
    return pos + 8 + n


@njit(cache=True, error_model="numpy")
def _fits(rec: np.ndarray, n_rec: int, tlog_used: int) -> bool:
    """Whether the frames of the records ``rec[:n_rec]`` (and the ACK on the API link) fit one
    datagram per link (:data:`WIRE_BYTES`), and their tlog records :data:`TLOG_BYTES`."""
    size = np.zeros(2, np.int64)
    logged = np.zeros(2, np.int64)
    size[0], logged[0] = _ACK_FRAME, tlog_used + 8 + _ACK_FRAME
    for i in range(n_rec):
        r = rec[i]
        size[r[R_LINK]] += r[R_STOP] - r[R_START]
        logged[r[R_LINK]] += r[R_STOP] - r[R_START] + 8 * r[R_COUNT]
    return (size[0] <= WIRE_BYTES and size[1] <= WIRE_BYTES and logged[0] <= TLOG_BYTES
            and logged[1] <= TLOG_BYTES)


@njit(cache=True, error_model="numpy")
def serve_standard(data: np.ndarray, kp: np.ndarray, std: np.ndarray, ob: np.ndarray,
                   state: np.ndarray, setpoint: np.ndarray, air: np.ndarray,
                   gains: np.ndarray, clear: np.ndarray, ip: np.ndarray, fp: np.ndarray,
                   geo: np.ndarray, tables: np.ndarray, out: np.ndarray, rec: np.ndarray,
                   wire: np.ndarray, tlog: np.ndarray, api_last: np.ndarray,
                   res: np.ndarray) -> int:
    """Serve the datagram ``data`` if it is the standard one (module docstring) and the
    vehicle is in the steady regime; returns :data:`SERVED`, :data:`PARTIAL`,
    :data:`DECLINED` or :data:`NOT_STANDARD`.

    ``kp``: layout ``I_SYSID, I_LOG, I_EPOCH``; ``ip``, ``fp``, ``geo``, ``tables``, ``out``,
    ``rec``: :func:`sitl.mavlink.stretches.run_stretches`'s, with ``ip[I_TICK]`` the tick count,
    ``ip[I_IDLE_END]`` :meth:`sitl.vehicle.vehicle.Vehicle.grant_idle_end` (-1: not steady:
    declined),
    ``ip[I_WRITE_ROW]`` Offboard, both links able to pack hot frames (no signing); ``ob``:
    ``Vehicle.ob``. Declined (nothing changed): a setpoint in another frame or not a whole row,
    a grant with no tick to run or refused. Then it stores the setpoint and writes the tlog
    records of both received frames into ``tlog[0]`` and runs the grant's ticks; if they did
    not all run in stretches (:func:`sitl.mavlink.stretches.run_stretches`: a due message that is
    not
    hot, the end of the idle time, a stretch that is not clear, a full buffer) or their frames
    and the ACK do not fit one datagram per link, it returns :data:`PARTIAL` with ``res``
    (layout ``S_*``) saying where, the records in ``rec``. Served: ``wire[link]`` holds the
    link's datagram (the API link's telemetry, then the COMMAND_ACK), ``tlog[link]`` its tlog
    records, ``api_last`` the record of the latest API telemetry, ``ip`` the sequence numbers.
    """
    t0 = ip[I_TICK]
    if not read_standard(data, kp[I_SYSID], std):
        return NOT_STANDARD
    if std[O_FRAME] != LOCAL_NED or ip[I_IDLE_END] < 0:
        return DECLINED
    target = std[O_TARGET:O_TARGET + 11]
    if offboard_row(target, np.empty(10)) != ROW_FULL:
        return DECLINED
    k = grant_ticks(std[O_PARAMS], std[O_PARAMS + 1], std[O_PARAMS + 2], t0)
    if k <= 0:
        return DECLINED
    store_offboard(ob, target)
    end = t0 + k
    tick_us, epoch, log = fp[1], kp[I_EPOCH], kp[I_LOG] != 0
    used = 0
    if log:
        split, stamp = int(std[O_SPLIT]), epoch + int(np.rint(t0 * tick_us))
        used = _log(tlog[0], 0, stamp, data[:split])
        used = _log(tlog[0], used, stamp, data[split:])
    ip[I_END] = end
    t, n_rec, status = run_stretches(state, setpoint, ob[OB_ROW:OB_REF_VEL], air, gains, clear,
                                     ip, fp, geo, tables, out, rec)
    res[S_T0], res[S_TICK], res[S_END], res[S_RECORDS] = t0, t, end, n_rec
    res[S_STATUS], res[S_TLOG] = status, used
    if t < end or status != DONE or not _fits(rec, n_rec, used):
        return PARTIAL
    if ip[I_WRITE_ROW]:
        row_ref_vel(ob)  # (Vehicle.stretches_ran)
    pos = np.zeros(2, np.int64)
    logged = np.zeros(2, np.int64)
    logged[0] = used
    frames = np.zeros(2, np.int64)
    res[S_API_SENT] = 0
    for i in range(n_rec):
        r = rec[i]
        link, a, b = r[R_LINK], r[R_START], r[R_STOP]
        wire[link, pos[link]:pos[link] + b - a] = out[a:b]
        if log:
            stamp, start = epoch + int(np.rint(r[R_TICK] * tick_us)), a
            for j in range(r[R_COUNT]):
                stop = a + r[R_ENDS + j]
                logged[link] = _log(tlog[link], logged[link], stamp, out[start:stop])
                start = stop
        pos[link] += b - a
        frames[link] += r[R_COUNT]
        if link == 0:
            api_last[:] = r
            res[S_API_SENT] = 1
    a = pos[0]
    pos[0] = frame_ack(wire[0], a, CMD_LOCKSTEP_GRANT, _ACCEPTED, end & TICKS_MASK,
                       int(std[O_GRANT_SRC]), int(std[O_GRANT_COMP]), ip[I_SEQ], ip[I_SYS],
                       ip[I_COMP])
    ip[I_SEQ] = (ip[I_SEQ] + 1) & 0xFF
    frames[0] += 1
    if log:
        logged[0] = _log(tlog[0], logged[0], epoch + int(np.rint(end * tick_us)),
                         wire[0, a:pos[0]])
    res[S_WIRE], res[S_WIRE + 1] = pos[0], pos[1]
    res[S_TLOG], res[S_TLOG + 1] = logged[0], logged[1]
    res[S_FRAMES], res[S_FRAMES + 1] = frames[0], frames[1]
    return SERVED


assert REC_SIZE == 15  # api_last is a record

#: What :func:`serve_loop` returns besides the statuses of :func:`serve_standard` of the
#: datagram it stopped at (in ``buf``, ``res[S_SIZE]`` bytes): every datagram served and
#: nothing waiting, or the time is up (``kp[I_UNTIL_NS]``); the GCS link has a datagram;
#: the tlog or latency buffers are full; ``poll`` failed (a signal: EINTR).
IDLE, GCS_READY, FULL, INTERRUPTED = 4, 5, 6, 7
#: More ``kp`` entries of :func:`serve_loop`: the poll timeout [ms] (0: read what is waiting,
#: no poll), when to return at the latest (``perf_counter`` [ns]), the ticks of COM_OF_LOSS_T
#: + 1 in Offboard (-1: Hold, ``ip[I_IDLE_END]`` stays), the API and GCS sockets, record
#: latencies (0/1).
I_WAIT_MS, I_UNTIL_NS, I_LOSS, I_API_FD, I_GCS_FD, I_LATENCY = 3, 4, 5, 6, 7, 8
LOOP_KP_SIZE = 9
#: ``acc`` of :func:`serve_loop`: datagrams served, ticks run, the tick count reached, the
#: tick count at the latest setpoint, its wall time [ns]; per link (API, GCS) frames and
#: bytes sent, the tlog bytes in ``logs``, whether its stream schedule changed and its next
#: sequence number; the latencies in ``lats``.
(A_SERVED, A_TICKS, A_TICK, A_T0, A_WALL_NS, A_FRAMES, A_BYTES, A_LOGGED, A_STREAMED, A_SEQ,
 A_LATENCIES) = 0, 1, 2, 3, 4, 5, 7, 9, 11, 13, 15
ACC_SIZE = 16
#: Bytes of ``logs`` per link, latencies in ``lats``.
LOG_BYTES = 1 << 16
LATENCIES = 1024
S_SIZE = RES_SIZE  # (res entry of serve_loop: the size of the datagram it stopped at)
LOOP_RES_SIZE = RES_SIZE + 1


@njit(cache=True, error_model="numpy")
def _now_ns(ts: np.ndarray) -> int:
    """``time.perf_counter()`` [ns] (``ts``: a 2-element int64 scratch: struct timespec)."""
    libc.clock_gettime(libc.CLOCK_MONOTONIC, ts.ctypes.data)
    return ts[0] * 1_000_000_000 + ts[1]


@njit(cache=True, error_model="numpy")
def serve_loop(buf: np.ndarray, kp: np.ndarray, pollfd: np.ndarray, addr: np.ndarray,
               std: np.ndarray, ob: np.ndarray, state: np.ndarray, setpoint: np.ndarray,
               air: np.ndarray, gains: np.ndarray, clear: np.ndarray, ip: np.ndarray,
               fp: np.ndarray, geo: np.ndarray, tables: np.ndarray, out: np.ndarray,
               rec: np.ndarray, wire: np.ndarray, tlog: np.ndarray, api_last: np.ndarray,
               res: np.ndarray, acc: np.ndarray, logs: np.ndarray, lats: np.ndarray) -> int:
    """Receive the API link's datagrams and serve them with :func:`serve_standard`, sending
    each link's datagram (``sendto`` to ``addr[link]``, a ``struct sockaddr_in``), until one is
    not served (its status is returned, the datagram in ``buf``) or :data:`IDLE`,
    :data:`GCS_READY`, :data:`FULL`, :data:`INTERRUPTED`; with ``kp[I_WAIT_MS]`` 0 it reads
    (no ``poll``) and serves one datagram (:data:`SERVED`) at most.

    ``kp``: :func:`serve_standard`'s and ``I_WAIT_MS`` .. ``I_LATENCY``; ``pollfd``: the two
    ``struct pollfd`` (API, GCS) as int32 pairs; ``ip``: as for :func:`serve_standard`, its
    tick count, idle end and sequence numbers carried from one datagram to the next. What
    the served datagrams change beyond the arrays the kernels keep is summed in ``acc``
    (layout ``A_*``, the caller zeroes it), with their tlog records in ``logs[link]`` and
    their setpoint latencies [s] in ``lats``.
    """
    ts = np.zeros(2, np.int64)
    wait_ms, until, log = kp[I_WAIT_MS], kp[I_UNTIL_NS], kp[I_LOG] != 0
    while True:
        if (log and max(acc[A_LOGGED], acc[A_LOGGED + 1]) + TLOG_BYTES > logs.shape[1]) or \
                acc[A_LATENCIES] >= lats.shape[0]:
            return FULL
        if wait_ms > 0:
            now = _now_ns(ts)
            if now >= until:
                return IDLE
            timeout = min(wait_ms, (until - now) // 1_000_000 + 1)
            pollfd[1] = libc.POLLIN
            pollfd[3] = libc.POLLIN
            ready = libc.poll(pollfd.ctypes.data, 2, timeout)
            if ready < 0:
                return INTERRUPTED
            if ready == 0:
                continue
            if pollfd[3] >> 16:  # revents of the GCS link
                return GCS_READY
        n = libc.recv(kp[I_API_FD], buf.ctypes.data, buf.shape[0], libc.MSG_DONTWAIT)
        if n < 0 or (n == 0 and wait_ms == 0):
            return IDLE  # nothing waiting (or a refused earlier send: Python's recv skips it)
        if n == 0:
            continue  # an empty datagram: nothing to handle
        received = _now_ns(ts) if kp[I_LATENCY] else 0
        if kp[I_LOSS] >= 0 and ip[I_IDLE_END] >= 0:
            ip[I_IDLE_END] = ip[I_TICK] + kp[I_LOSS]
        res[S_SIZE] = n
        if kp[I_LATENCY]:  # (to the start of the grant's first tick, in serve_standard)
            lats[acc[A_LATENCIES]] = 1e-9 * (_now_ns(ts) - received)
        status = serve_standard(buf[:n], kp, std, ob, state, setpoint, air, gains, clear, ip,
                                fp, geo, tables, out, rec, wire, tlog, api_last, res)
        if status != SERVED:
            return status
        t = res[S_TICK]
        acc[A_SERVED] += 1
        acc[A_TICKS] += t - res[S_T0]
        acc[A_TICK], acc[A_T0] = t, res[S_T0]
        for link in range(2):
            size = res[S_WIRE + link]
            if size:
                libc.sendto(kp[I_API_FD + link], wire[link].ctypes.data, size, 0,
                            addr[link].ctypes.data, libc.SOCKADDR_IN_SIZE)  # (fails: lost)
                acc[A_FRAMES + link] += res[S_FRAMES + link]
                acc[A_BYTES + link] += size
            if log:
                a, b = acc[A_LOGGED + link], res[S_TLOG + link]
                logs[link, a:a + b] = tlog[link, :b]
                acc[A_LOGGED + link] = a + b
        acc[A_STREAMED] |= res[S_API_SENT]
        acc[A_STREAMED + 1] |= res[S_WIRE + 1] > 0
        acc[A_SEQ], acc[A_SEQ + 1] = ip[I_SEQ], ip[I_SEQ + 1]  # (ip's go on in a PARTIAL)
        ip[I_TICK] = t
        acc[A_WALL_NS] = _now_ns(ts)
        acc[A_LATENCIES] += kp[I_LATENCY]
        if wait_ms == 0:
            return SERVED  # (one datagram: MavlinkServer.poll_one)
