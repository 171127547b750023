"""Silent stretches of control ticks in compiled code: the clearance test of a batch and the
lockstep runner of whole grants (numba).

:func:`clear_ticks` is the rule that lets :class:`sitl.vehicle.vehicle.Vehicle` run a batch of
ticks as
one kernel call (it stays clear of the ground and of the geofence boundaries, see
``Vehicle._batch_len``). :func:`run_stretches` is the loop of
:meth:`sitl.mavlink.server.MavlinkServer.run_ticks` for a vehicle that flies steadily (armed,
airborne,
Hold or Offboard with a constant setpoint row): stretches up to the next tick at which a stream
falls due on either link, each one batch (:func:`clear_ticks`, :func:`sitl.model.stepping.advance`),
and at its end the hot telemetry that fell due (:func:`sitl.mavlink.hotframes.pack_hot`, the stream
schedules :mod:`sitl.mavlink.streams`) framed into a buffer, with a record per link and tick for the
caller to queue (:meth:`sitl.mavlink.endpoint.Endpoint.send_framed`). It stops, with everything up
to
there done exactly as the Python loop does it, where the Python loop has to go on: a stretch
that is no batch, a due message that is not hot (or a link that signs, or a value that does not
fit), a full buffer. Same IEEE operations in the same order as the Python code they replace
(no fast-math), so the same bits.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from sitl.mavlink.hotframes import ATT, ATTQ, GPI, HUD, LPN, THROTTLE_ARMED, pack_hot
from sitl.mavlink.streams import META, NEXT_TICK, due_ids, peek_due
from sitl.model.stepping import advance
from sitl.vehicle.kernels import clear_ticks

#: Integer parameters of :func:`run_stretches` (``ip``): current tick, end tick, the tick up
#: to which the mode logic is idle (exclusive), geofence breached, write ``row`` into the
#: setpoint at each stretch (Offboard), per link (API, GCS) its next sequence number and
#: whether hot frames may be packed (0 on a signing link); then the ones that do not change:
#: physics steps per tick, per link its system id and component id.
(I_TICK, I_END, I_IDLE_END, I_BREACHED, I_WRITE_ROW, I_SEQ, I_PACK, I_PPC, I_SYS,
 I_COMP) = 0, 1, 2, 3, 4, 5, 7, 9, 10, 12
IP_SIZE = 14
#: Float parameters (``fp``): physics step [s], control period [us].
F_DT, F_TICK_US = 0, 1
#: Columns of a record of frames (``rec``): link (0 API, 1 GCS), tick, its first and last + 1
#: byte in ``out``, number of frames, their message ids (5), the end of each frame (5),
#: counted from the record's first byte.
R_LINK, R_TICK, R_START, R_STOP, R_COUNT, R_IDS, R_ENDS = 0, 1, 2, 3, 4, 5, 10
REC_SIZE = 15
#: Records and bytes one call may produce (it stops before it could exceed them).
MAX_RECORDS = 64
OUT_BYTES = MAX_RECORDS * 192
_MAX_HOT = 212  # bytes of the five hot frames, at most
#: What :func:`run_stretches` returns besides the tick: done (or stopped before a stretch the
#: Python loop runs), or stopped at a due tick whose messages the Python loop sends.
DONE, SEND_DUE = 0, 1


@njit(cache=True, error_model="numpy")
def stretch_end(next_api: float, next_gcs: float, t: int, end: int) -> int:
    """Where the stretch of ticks from ``t`` ends: at the next tick at which a stream falls
    due on either link (``next_api``, ``next_gcs``: their first due ticks, inf if none), at
    ``end`` at the latest, after one tick at least."""
    stop = next_api if next_api < next_gcs else next_gcs
    if stop > end:
        return end
    if stop <= t:
        return t + 1
    return int(stop)


@njit(cache=True, error_model="numpy", inline="always")
def _all_hot(ids: np.ndarray, n: int) -> bool:
    for i in range(n):
        mid = ids[i]
        if mid != LPN and mid != ATT and mid != ATTQ and mid != GPI and mid != HUD:
            return False
    return True


@njit(cache=True, error_model="numpy")
def run_stretches(state: np.ndarray, setpoint: np.ndarray, row: np.ndarray, air: np.ndarray,
                  gains: np.ndarray, clear: np.ndarray, ip: np.ndarray, fp: np.ndarray,
                  geo: np.ndarray, tables: np.ndarray, out: np.ndarray,
                  rec: np.ndarray) -> tuple:
    """Run the ticks ``ip[I_TICK] .. ip[I_END]`` of a steadily flying vehicle as
    :meth:`sitl.mavlink.server.MavlinkServer.run_ticks` does, as far as compiled code can (module
    docstring); ``geo``: :func:`sitl.mavlink.hotframes.pack_hot`'s; ``tables[0]``, ``tables[1]``:
    the
    API and GCS stream schedules. Updates
    ``state``, ``setpoint``, the tables and the sequence numbers in ``ip`` in place; returns
    ``(tick reached, records written, DONE or SEND_DUE)``."""
    t, end, idle_end = ip[I_TICK], ip[I_END], ip[I_IDLE_END]
    tick_us = fp[F_TICK_US]
    ids = np.empty((2, tables.shape[2]), np.int64)  # per link: the due ids, frame ends
    ends = np.empty((2, 5), np.int64)
    counts = np.zeros(2, np.int64)
    starts = np.zeros(2, np.int64)
    n_rec, pos = 0, 0
    while t < end:
        if n_rec + 2 > MAX_RECORDS or pos + 2 * _MAX_HOT > out.shape[0]:
            return t, n_rec, DONE
        na, ng = tables[0, META, NEXT_TICK], tables[1, META, NEXT_TICK]
        k = min(stretch_end(na, ng, t, end) - t, idle_end - t)  # Vehicle._batch_len of it
        if k < 2:
            return t, n_rec, DONE
        k = clear_ticks(state[0], k, clear, ip[I_BREACHED] != 0)
        if k < 2:
            return t, n_rec, DONE
        if ip[I_WRITE_ROW]:  # Vehicle._tick_offboard of a whole row
            setpoint[0, :10] = row
        advance(state, setpoint, air, gains, fp[F_DT], ip[I_PPC], k)
        t += k
        if t < na and t < ng:
            continue
        now = np.rint(t * tick_us)  # Vehicle.time_us
        due = (t >= na, t >= ng)
        p = pos
        for link in range(2):  # MavlinkServer._send_due: API first; nothing sent unless all
            if due[link]:
                c = counts[link] = peek_due(tables[link], now, ids[link])
                if not (ip[I_PACK + link] and _all_hot(ids[link], c)):
                    return t, n_rec, SEND_DUE
                size = pack_hot(out[p:], ends[link], ids[link], c, state[0], int(now) // 1000,
                                geo, THROTTLE_ARMED, ip[I_SEQ + link], ip[I_SYS + link],
                                ip[I_COMP + link])  # (steady: armed)
                if c and ends[link, :c].min() < 0:  # a value that does not fit: Python
                    return t, n_rec, SEND_DUE  # drops that message and counts it
                starts[link] = p
                p += size
        for link in range(2):
            if due[link]:
                due_ids(tables[link], now, tick_us, ids[link])
                c = counts[link]
                r = rec[n_rec]
                r[R_LINK], r[R_TICK], r[R_START], r[R_COUNT] = link, t, starts[link], c
                r[R_STOP] = starts[link] + (ends[link, c - 1] if c else 0)
                for j in range(c):
                    r[R_IDS + j], r[R_ENDS + j] = ids[link, j], ends[link, j]
                ip[I_SEQ + link] = (ip[I_SEQ + link] + c) & 0xFF
                n_rec += 1
        pos = p
    return t, n_rec, DONE
