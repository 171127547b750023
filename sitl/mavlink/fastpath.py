"""The lockstep station's standard datagram in compiled code (numba): read it
(:func:`read_standard`) and, while the vehicle flies steadily, serve it whole
(:func:`serve_standard`, the steady-grant kernel).

Every outer tick a lockstep station sends each vehicle one datagram: a
SET_POSITION_TARGET_LOCAL_NED and the time grant (COMMAND_LONG MAV_CMD_USER_1), MAVLink 2,
signed on a signing link (docs/sitl.md "Lockstep protocol"; the signatures checked and made
by :mod:`common.mavlink.signatures`). :func:`read_standard` recognises exactly that
datagram with the project's frame reader (:func:`common.mavlink.scan.scan`: no unknown
incompatibility flags, CRC-16/MCRF4XX with the CRC extra, trailing-zero truncated payloads
padded, longer ones truncated), checks that both frames are addressed to us and decodes the
setpoint with :func:`sitl.mavlink.setpoints.decode_target`; in the usual frame,
MAV_FRAME_LOCAL_NED, it also converts it to ENU (:func:`sitl.mavlink.setpoints.to_enu`).
Anything else (other or more frames, unsigned frames on a signing link or signed ones on
another, a signature that does not hold or is not newer than its known stream's, a bad CRC,
garbage, another target, another
command, a setpoint the decoder rejects) is not the standard datagram and takes the general
path, which reads, rejects and reports it.

:func:`serve_standard` does, for the standard datagram of a vehicle in the steady regime,
what the Python path does with it, in the same order: the setpoint
(:func:`sitl.vehicle.kernels.store_offboard`), the grant's checks and ticks
(:func:`sitl.mavlink.commands.grant_ticks`, :func:`sitl.mavlink.stretches.run_stretches`), the
telemetry that fell due and the ACK (:func:`common.mavlink.framing.frame_ack`) framed into one
datagram per link (:data:`WIRE_BYTES`), the tlog records of what was received and sent. Where
it cannot go on it declines before changing anything, or stops at a point the Python path
resumes from (:data:`PARTIAL`). :func:`serve_loop` receives, serves and answers datagram after
datagram. Their buffers are one :data:`SERVE` record and the stretch runner's (:func:`buffers`
makes them all, for the server and the kernel warm-up).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.mavutil import UDP_MAX_PACKET_LEN

from common.mavlink import libc
from common.mavlink.constants import CMD_LOCKSTEP_GRANT, MAX_DATAGRAM, TICKS_MASK
from common.mavlink.framing import ACK_EXTRA, ACK_SIZE, CRC_SIZE, HEADER_SIZE, frame_ack
from common.mavlink.scan import FRAME, OK, SIGNED, entry, payload, scan, table
from common.mavlink.signatures import (
    SIGNATURE_SIZE,
    accept_frames,
    check_frame,
    sign_frame,
    stream_of,
    stream_row,
)
from sitl.mavlink.commands import grant_ticks
from sitl.mavlink.hotframes import HOT_IDS
from sitl.mavlink.setpoints import decode_target, to_enu
from sitl.mavlink.stretches import DONE, FRAMES, MAX_RECORDS, OUT_BYTES, RUN, run_stretches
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
_SP_ID, _SP_SIZE = _SP.id, _SP.unpacker.size
_CMD_ID, _CMD_SIZE = _CMD.id, _CMD.unpacker.size
_SP_EXTRA, _CMD_EXTRA = _SP.crc_extra, _CMD.crc_extra
LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED
_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
_ACK_FRAME = HEADER_SIZE + ACK_SIZE + CRC_SIZE  # bytes of a COMMAND_ACK frame, at most
#: What :func:`serve_standard` returns: not the standard datagram (the general path reads
#: it); standard (values in the record) but not for this kernel (nothing changed: the Python
#: path handles it); served up to a point the Python path goes on from; served.
NOT_STANDARD, DECLINED, PARTIAL, SERVED = 0, 1, 2, 3
#: What :func:`serve_loop` returns besides the statuses of :func:`serve_standard` of the
#: datagram it stopped at (in ``buf``, ``size`` bytes): every datagram served and nothing
#: waiting, or the time is up (``until_ns``); the GCS link has a datagram; the tlog or latency
#: buffers are full; ``poll`` failed (a signal: EINTR).
IDLE, GCS_READY, FULL, INTERRUPTED = 4, 5, 6, 7
#: The largest datagram a link sends, the bytes of a link's tlog records of one datagram
#: served (stamps, received frames, sent frames) and of the records summed in the loop, the
#: setpoint latencies it keeps.
WIRE_BYTES = MAX_DATAGRAM
TLOG_BYTES = 4096
LOG_BYTES = 1 << 16
LATENCIES = 1024
#: The steady-grant kernels' record. Set by the caller: our system id, write tlog records,
#: the tlog stamp epoch [us], the poll timeout [ms] (0: read what is waiting, no poll), when to
#: return at the latest (``perf_counter`` [ns]), the ticks of COM_OF_LOSS_T + 1 in Offboard
#: (-1: Hold), the API and GCS sockets, record latencies. The standard datagram read
#: (:func:`read_standard`): the setpoint (ENU in frame LOCAL_NED, else NED), its frame, the
#: grant's param1 .. param3 and sender, where its frame starts. The datagram served
#: (:func:`serve_standard`): the tick count before, reached, the grant's end, the records of
#: :func:`sitl.mavlink.stretches.run_stretches` and its status, per link the bytes in ``wire``
#: and ``tlog`` and the frames in ``wire``, whether ``api_last`` changed, the datagram's size.
#: Summed over the datagrams :func:`serve_loop` served (the caller zeroes them): how many, the
#: ticks run, the tick count reached and before the last one, the wall time [ns] of the last,
#: per link the frames and bytes sent, the tlog bytes in ``logs``, whether its stream
#: schedule changed and its next sequence number; the latencies in ``lats``. Buffers: the
#: datagram received, the two ``struct pollfd`` (API, GCS) and ``sockaddr_in``, each link's
#: datagram and tlog records of one datagram, the summed tlog records, the latencies [s].
SERVE = np.dtype([
    ("sysid", np.int64), ("log", np.int64), ("epoch", np.int64), ("wait_ms", np.int64),
    ("until_ns", np.int64), ("loss", np.int64), ("fd", np.int64, 2), ("latency", np.int64),
    ("target", np.float64, 11), ("frame", np.int64), ("params", np.float64, 3),
    ("grant_src", np.int64), ("grant_comp", np.int64), ("split", np.int64),
    ("t0", np.int64), ("reached", np.int64), ("end", np.int64), ("records", np.int64),
    ("status", np.int64), ("wire_size", np.int64, 2), ("tlog_size", np.int64, 2),
    ("frames", np.int64, 2), ("api_sent", np.int64), ("size", np.int64),
    ("served", np.int64), ("ran", np.int64), ("last_tick", np.int64), ("last_t0", np.int64),
    ("wall_ns", np.int64), ("sent_frames", np.int64, 2), ("sent_bytes", np.int64, 2),
    ("logged", np.int64, 2), ("streamed", np.int64, 2), ("next_seq", np.int64, 2),
    ("latencies", np.int64),
    ("buf", np.uint8, UDP_MAX_PACKET_LEN), ("pollfd", np.int32, 4),
    ("addr", np.uint8, (2, libc.SOCKADDR_IN_SIZE)), ("wire", np.uint8, (2, WIRE_BYTES)),
    ("tlog", np.uint8, (2, TLOG_BYTES)), ("logs", np.uint8, (2, LOG_BYTES)),
    ("lats", np.float64, LATENCIES),
    ("station", np.int64, 2),  # the only sender served (sysid, compid; -1: any), else declined
    # the only address served (sitl.mavlink.admission: the holder; its sockaddr_in's family,
    # port and IPv4 address) if ``held`` is 1; 0: nobody holds the vehicle yet, -1: anyone;
    # the address of the datagram received (a sockaddr_in) and its length
    ("held", np.int64), ("holder", np.uint8, 8), ("sender", np.uint8, libc.SOCKADDR_IN_SIZE),
    ("sender_len", np.uint32, 1),
])
#: The sums of :data:`SERVE` that :func:`serve_loop` adds to (zeroed by the caller).
SUMS = ("served", "ran", "last_tick", "last_t0", "wall_ns", "sent_frames", "sent_bytes",
        "logged", "streamed", "next_seq", "latencies")
#: The ids :func:`read_standard` decodes: :func:`common.mavlink.scan.scan`'s table.
STANDARD = table((_SP_ID, _CMD_ID))
#: The ids :func:`serve_standard` sends (their CRC extras, for signing).
_SENT = table((*sorted(HOT_IDS), mavlink.MAVLINK_MSG_ID_COMMAND_ACK))


def buffers() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The compiled serving's buffers: the :data:`SERVE` record (an array of one), the
    :data:`sitl.mavlink.stretches.RUN` record (an array of one), the stretch runner's
    :data:`sitl.mavlink.stretches.FRAMES` records and frame bytes, the record of the latest
    API telemetry (an array of one)."""
    return (np.zeros(1, SERVE), np.zeros(1, RUN), np.zeros(MAX_RECORDS, FRAMES),
            np.zeros(OUT_BYTES, np.uint8), np.zeros(1, FRAMES))


@njit(cache=True, error_model="numpy")
def _signed_pair(data: np.ndarray, frames: np.ndarray, s, streams: np.ndarray) -> tuple:
    """Whether the two signed frames ``frames[:2]`` of ``data`` (the setpoint and the grant)
    are of one stream of the table ``streams`` and their CRCs and signatures hold with the API
    link's :data:`common.mavlink.signatures.SIGN` record ``s``, with timestamps newer than the
    stream's, in order: ``(the stream's row, the grant's timestamp)``, the row -1 if not. If
    they hold their ends are moved before their signatures (for
    :func:`common.mavlink.scan.payload`); nothing else changes."""
    f_sp, f_cmd = frames[0], frames[1]
    stream = stream_of(data, f_sp.start, f_sp.end)
    if stream_of(data, f_cmd.start, f_cmd.end) != stream:
        return -1, 0
    row = stream_row(streams, stream)
    if row < 0:
        return -1, 0  # a new stream: the general path's rules (common.mavlink.signing)
    first = check_frame(data, f_sp.start, f_sp.end, _SP_EXTRA, s.key, streams[row].stamp)
    if first < 0:
        return -1, 0
    last = check_frame(data, f_cmd.start, f_cmd.end, _CMD_EXTRA, s.key, first)
    if last < 0:
        return -1, 0
    f_sp.end -= SIGNATURE_SIZE
    f_cmd.end -= SIGNATURE_SIZE
    return row, last


@njit(cache=True, error_model="numpy")
def read_standard(data: np.ndarray, sysid: int, serve: np.ndarray, signs: np.ndarray,
                  streams: np.ndarray) -> bool:
    """Whether ``data`` is exactly the standard datagram (module docstring) for system
    ``sysid``, with an accepted setpoint; its values into the :data:`SERVE` record
    ``serve[0]``. ``signs``: both links' :data:`common.mavlink.signatures.SIGN` records; with
    signing on the API link both frames must be signed, of a known stream, newer than its
    last (``streams``: the vehicle's stream table) and hold: then they are accepted (the
    stream, the link's counters and timestamp move on, as the general path moves them)."""
    sv = serve[0]
    frames = np.empty(3, FRAME)
    if scan(data, STANDARD, frames) != 2:
        return False
    f_sp, f_cmd = frames[0], frames[1]
    s = signs[0]
    status = SIGNED if s.on else OK
    if f_sp.status != status or f_sp.id != _SP_ID or f_cmd.status != status \
            or f_cmd.id != _CMD_ID:
        return False
    station = sv.station
    if station[0] >= 0 and not (f_sp.src == f_cmd.src == station[0]
                                and (station[1] < 0 or f_sp.comp == f_cmd.comp == station[1])):
        return False  # another sender: the general path decides (sitl.mavlink.admission)
    row, stamp = -1, 0
    if s.on:
        row, stamp = _signed_pair(data, frames, s, streams)
        if row < 0:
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
    if not decode_target(int(sp[48] | sp[49] << 8), vals, sv.target):
        return False
    if s.on:
        accept_frames(signs, 0, streams, row, stamp, 2)
    sv.frame = sp[52]
    if sp[52] == LOCAL_NED:
        to_enu(sv.target)
    sv.params[:] = cmd[0:12].copy().view(np.float32).astype(np.float64)
    sv.grant_src, sv.grant_comp, sv.split = f_cmd.src, f_cmd.comp, f_cmd.start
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
def _fits(rec: np.ndarray, n_rec: int, tlog_used: int, signs: np.ndarray) -> bool:
    """Whether the frames of the records ``rec[:n_rec]`` (and the ACK on the API link) fit one
    datagram per link (:data:`WIRE_BYTES`), and their tlog records :data:`TLOG_BYTES`; on a
    link that signs (``signs``) each frame with its signature."""
    size = np.zeros(2, np.int64)
    logged = np.zeros(2, np.int64)
    ack = _ACK_FRAME + (SIGNATURE_SIZE if signs[0].on else 0)
    size[0], logged[0] = ack, tlog_used + 8 + ack
    for i in range(n_rec):
        r = rec[i]
        more = r.count * SIGNATURE_SIZE if signs[r.link].on else 0
        size[r.link] += r.stop - r.start + more
        logged[r.link] += r.stop - r.start + more + 8 * r.count
    return (size[0] <= WIRE_BYTES and size[1] <= WIRE_BYTES and logged[0] <= TLOG_BYTES
            and logged[1] <= TLOG_BYTES)


@njit(cache=True, error_model="numpy")
def serve_standard(data: np.ndarray, serve: np.ndarray, run: np.ndarray, rec: np.ndarray,
                   out: np.ndarray, api_last: np.ndarray, ob: np.ndarray, state: np.ndarray,
                   setpoint: np.ndarray, air: np.ndarray, gains: np.ndarray, clear: np.ndarray,
                   geo: np.ndarray, tables: np.ndarray, signs: np.ndarray,
                   streams: np.ndarray) -> int:
    """Serve the datagram ``data`` if it is the standard one (module docstring) and the
    vehicle is in the steady regime; returns :data:`SERVED`, :data:`PARTIAL`,
    :data:`DECLINED` or :data:`NOT_STANDARD`.

    ``serve``, ``run``, ``rec``, ``out``, ``api_last``: :func:`buffers`, with ``run.tick`` the
    tick count, ``run.idle_end`` :meth:`sitl.vehicle.batching.Batching.grant_idle_end` (-1: not
    steady: declined), ``run.write_row`` Offboard, both links able to pack hot frames; ``signs``,
    ``streams``: both links' signing records and the stream table (:func:`read_standard`; a
    signing link's frames are signed as they go into its datagram); ``ob``: ``Vehicle.ob``;
    the rest :func:`sitl.mavlink.stretches.run_stretches`'s.
    Declined (nothing changed): a setpoint in another frame or not a whole row, a grant with
    no tick to run or refused. Then it stores the setpoint and writes the tlog records of both
    received frames into ``tlog[0]`` and runs the grant's ticks; if they did not all run in
    stretches (a due message that is not hot, the end of the idle time, a stretch that is not
    clear, a full buffer) or their frames and the ACK do not fit one datagram per link, it
    returns :data:`PARTIAL` with the record saying where, the records in ``rec``. Served:
    ``wire[link]`` holds the link's datagram (the API link's telemetry, then the COMMAND_ACK),
    ``tlog[link]`` its tlog records, ``api_last`` the record of the latest API telemetry,
    ``run.seq`` the sequence numbers.
    """
    sv, p = serve[0], run[0]
    t0 = p.tick
    if not read_standard(data, sv.sysid, serve, signs, streams):
        return NOT_STANDARD
    if sv.frame != LOCAL_NED or p.idle_end < 0:
        return DECLINED
    target = sv.target
    if offboard_row(target, np.empty(10)) != ROW_FULL:
        return DECLINED
    k = grant_ticks(sv.params[0], sv.params[1], sv.params[2], t0)
    if k <= 0:
        return DECLINED
    store_offboard(ob, target)
    end = t0 + k
    tick_us, epoch, log = p.tick_us, sv.epoch, sv.log != 0
    used = 0
    if log:
        split, stamp = sv.split, epoch + int(np.rint(t0 * tick_us))
        used = _log(sv.tlog[0], 0, stamp, data[:split])
        used = _log(sv.tlog[0], used, stamp, data[split:])
    p.end = end
    t, n_rec, status = run_stretches(state, setpoint, ob[OB_ROW:OB_REF_VEL], air, gains, clear,
                                     run, geo, tables, out, rec)
    sv.t0, sv.reached, sv.end, sv.records, sv.status = t0, t, end, n_rec, status
    sv.tlog_size[0] = used
    if t < end or status != DONE or not _fits(rec, n_rec, used, signs):
        return PARTIAL
    if p.write_row:
        row_ref_vel(ob)  # (Batching.stretches_ran)
    pos = np.zeros(2, np.int64)
    logged = np.zeros(2, np.int64)
    logged[0] = used
    frames = np.zeros(2, np.int64)
    sv.api_sent = 0
    for i in range(n_rec):
        r = rec[i]
        link, a = r.link, r.start
        wire, signed, stamp = sv.wire[link], signs[link].on, epoch + int(np.rint(r.tick * tick_us))
        start = a
        for j in range(r.count):
            stop = a + r.ends[j]
            at = pos[link]
            after = at + stop - start
            wire[at:after] = out[start:stop]
            if signed:
                after = sign_frame(wire, at, after, _SENT[entry(_SENT, r.ids[j])].extra,
                                   signs[link])
            if log:
                logged[link] = _log(sv.tlog[link], logged[link], stamp, wire[at:after])
            pos[link] = after
            start = stop
        frames[link] += r.count
        if link == 0:
            api_last[0] = r
            sv.api_sent = 1
    a = pos[0]
    pos[0] = frame_ack(sv.wire[0], a, CMD_LOCKSTEP_GRANT, _ACCEPTED, end & TICKS_MASK,
                       sv.grant_src, sv.grant_comp, p.seq[0], p.sys[0], p.comp[0])
    if signs[0].on:
        pos[0] = sign_frame(sv.wire[0], a, pos[0], ACK_EXTRA, signs[0])
    p.seq[0] = (p.seq[0] + 1) & 0xFF
    frames[0] += 1
    if log:
        logged[0] = _log(sv.tlog[0], logged[0], epoch + int(np.rint(end * tick_us)),
                         sv.wire[0, a:pos[0]])
    sv.wire_size[:] = pos
    sv.tlog_size[:] = logged
    sv.frames[:] = frames
    return SERVED


@njit(cache=True, error_model="numpy", inline="always")
def _from_holder(sender: np.ndarray, holder: np.ndarray) -> bool:
    """Whether the sockaddr_in ``sender`` has the family, port and address of ``holder``."""
    return (sender[:holder.shape[0]] == holder).all()


@njit(cache=True, error_model="numpy")
def _now_ns(ts: np.ndarray) -> int:
    """``time.perf_counter()`` [ns] (``ts``: a 2-element int64 scratch: struct timespec)."""
    libc.clock_gettime(libc.CLOCK_MONOTONIC, ts.ctypes.data)
    return ts[0] * 1_000_000_000 + ts[1]


@njit(cache=True, error_model="numpy")
def serve_loop(serve: np.ndarray, run: np.ndarray, rec: np.ndarray, out: np.ndarray,
               api_last: np.ndarray, ob: np.ndarray, state: np.ndarray, setpoint: np.ndarray,
               air: np.ndarray, gains: np.ndarray, clear: np.ndarray, geo: np.ndarray,
               tables: np.ndarray, signs: np.ndarray, streams: np.ndarray) -> int:
    """Receive the API link's datagrams and serve them with :func:`serve_standard`, sending
    each link's datagram (``sendto`` to ``addr[link]``, a ``struct sockaddr_in``), until one is
    not served (its status is returned, the datagram in ``buf``) or :data:`IDLE`,
    :data:`GCS_READY`, :data:`FULL`, :data:`INTERRUPTED`; with ``wait_ms`` 0 it reads (no
    ``poll``) and serves one datagram (:data:`SERVED`) at most. The arguments are
    :func:`serve_standard`'s; ``run`` carries the tick count, idle end and sequence numbers
    from one datagram to the next, what the served datagrams change beyond the arrays the
    kernels keep is summed in the :data:`SERVE` record (:data:`SUMS`)."""
    sv, p = serve[0], run[0]
    ts = np.zeros(2, np.int64)
    wait_ms, until, log = sv.wait_ms, sv.until_ns, sv.log != 0
    pollfd, buf = sv.pollfd, sv.buf
    while True:
        if (log and max(sv.logged[0], sv.logged[1]) + TLOG_BYTES > LOG_BYTES) or \
                sv.latencies >= LATENCIES:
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
        sv.sender_len[0] = libc.SOCKADDR_IN_SIZE
        n = libc.recvfrom(sv.fd[0], buf.ctypes.data, buf.shape[0], libc.MSG_DONTWAIT,
                          sv.sender.ctypes.data, sv.sender_len.ctypes.data)
        if n < 0 or (n == 0 and wait_ms == 0):
            return IDLE  # nothing waiting (or a refused earlier send: Python's recv skips it)
        if n == 0:
            continue  # an empty datagram: nothing to handle
        if sv.held >= 0 and (sv.held == 0 or not _from_holder(sv.sender, sv.holder)):
            sv.size = n
            return NOT_STANDARD  # not the holder's (or no holder yet): the general path
        received = _now_ns(ts) if sv.latency else 0
        if sv.loss >= 0 and p.idle_end >= 0:
            p.idle_end = p.tick + sv.loss
        sv.size = n
        if sv.latency:  # (to the start of the grant's first tick, in serve_standard)
            sv.lats[sv.latencies] = 1e-9 * (_now_ns(ts) - received)
        status = serve_standard(buf[:n], serve, run, rec, out, api_last, ob, state, setpoint,
                                air, gains, clear, geo, tables, signs, streams)
        if status != SERVED:
            return status
        t = sv.reached
        sv.served += 1
        sv.ran += t - sv.t0
        sv.last_tick, sv.last_t0 = t, sv.t0
        for link in range(2):
            size = sv.wire_size[link]
            if size:
                libc.sendto(sv.fd[link], sv.wire[link].ctypes.data, size, 0,
                            sv.addr[link].ctypes.data, libc.SOCKADDR_IN_SIZE)  # (fails: lost)
                sv.sent_frames[link] += sv.frames[link]
                sv.sent_bytes[link] += size
            if log:
                a, b = sv.logged[link], sv.tlog_size[link]
                sv.logs[link, a:a + b] = sv.tlog[link, :b]
                sv.logged[link] = a + b
        sv.streamed[0] |= sv.api_sent
        sv.streamed[1] |= sv.wire_size[1] > 0
        sv.next_seq[:] = p.seq  # (run's go on in a PARTIAL)
        p.tick = t
        sv.wall_ns = _now_ns(ts)
        sv.latencies += sv.latency
        if wait_ms == 0:
            return SERVED  # (one datagram: MavlinkServer.poll_one)
