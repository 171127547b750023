"""Silent stretches of control ticks in compiled code: the clearance test of a batch and the
lockstep runner of whole grants (numba).

:func:`clear_ticks` is the rule that lets :class:`sitl.vehicle.vehicle.Vehicle` run a batch of
ticks as
one kernel call (it stays clear of the ground and of the geofence boundaries, see
``Batching.length``). :func:`run_stretches` is the loop of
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
from sitl.mavlink.streams import due_ids, peek_due
from sitl.model.stepping import advance
from sitl.vehicle.kernels import clear_ticks

#: The parameters of :func:`run_stretches` (one record): the current tick, the end tick, the
#: tick up to which the mode logic is idle (exclusive), geofence breached, write ``row`` into
#: the setpoint at each stretch (Offboard), per link (API, GCS) its next sequence number and
#: whether hot frames may be packed (0 on a signing link); then the ones that do not change:
#: physics steps per tick, per link its system and component id, the physics step [s], the
#: control period [us].
RUN = np.dtype([("tick", np.int64), ("end", np.int64), ("idle_end", np.int64),
                ("breached", np.int64), ("write_row", np.int64), ("seq", np.int64, 2),
                ("pack", np.int64, 2), ("ppc", np.int64), ("sys", np.int64, 2),
                ("comp", np.int64, 2), ("dt", np.float64), ("tick_us", np.float64)])
#: A record of the frames of one link and tick (``rec`` rows): the link (0 API, 1 GCS), the
#: tick, its first and last + 1 byte in ``out``, the number of frames, their message ids and
#: the end of each, counted from the record's first byte.
FRAMES = np.dtype([("link", np.int64), ("tick", np.int64), ("start", np.int64),
                   ("stop", np.int64), ("count", np.int64), ("ids", np.int64, 5),
                   ("ends", np.int64, 5)])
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
                  gains: np.ndarray, clear: np.ndarray, run: np.ndarray, geo: np.ndarray,
                  tables: np.ndarray, out: np.ndarray, rec: np.ndarray) -> tuple:
    """Run the ticks ``run.tick .. run.end`` (``run``: a :data:`RUN` record array of one) of a
    steadily flying vehicle as :meth:`sitl.mavlink.ticks.TickRunner.run_ticks` does, as far as
    compiled code can (module docstring); ``geo``: :func:`sitl.mavlink.hotframes.pack_hot`'s;
    ``tables[0]``, ``tables[1]``: the API and GCS stream schedules
    (:data:`sitl.mavlink.streams.SCHEDULE`); the frames into ``out``,
    their :data:`FRAMES` records into ``rec``. Updates ``state``, ``setpoint``, the tables and
    the sequence numbers in ``run`` in place; returns ``(tick reached, records written, DONE
    or SEND_DUE)``."""
    p = run[0]
    t, end, idle_end, tick_us = p.tick, p.end, p.idle_end, p.tick_us
    ids = np.empty((2, tables[0].ids.shape[0]), np.int64)  # per link: the due ids, frame ends
    ends = np.empty((2, 5), np.int64)
    counts = np.zeros(2, np.int64)
    starts = np.zeros(2, np.int64)
    n_rec, pos = 0, 0
    while t < end:
        if n_rec + 2 > MAX_RECORDS or pos + 2 * _MAX_HOT > out.shape[0]:
            return t, n_rec, DONE
        na, ng = tables[0].next_tick, tables[1].next_tick
        k = min(stretch_end(na, ng, t, end) - t, idle_end - t)  # Batching.length of it
        if k < 2:
            return t, n_rec, DONE
        k = clear_ticks(state[0], k, clear, p.breached != 0)
        if k < 2:
            return t, n_rec, DONE
        if p.write_row:  # Modes.tick_offboard of a whole row
            setpoint[0, :10] = row
        advance(state, setpoint, air, gains, p.dt, p.ppc, k)
        t += k
        if t < na and t < ng:
            continue
        now = np.rint(t * tick_us)  # Vehicle.time_us
        due = (t >= na, t >= ng)
        q = pos
        for link in range(2):  # TickRunner._send_due: API first; nothing sent unless all
            if due[link]:
                c = counts[link] = peek_due(tables[link:link + 1], now, ids[link])
                if not (p.pack[link] and _all_hot(ids[link], c)):
                    return t, n_rec, SEND_DUE
                size = pack_hot(out[q:], ends[link], ids[link], c, state[0], int(now) // 1000,
                                geo, THROTTLE_ARMED, p.seq[link], p.sys[link],
                                p.comp[link])  # (steady: armed)
                if c and ends[link, :c].min() < 0:  # a value that does not fit: Python
                    return t, n_rec, SEND_DUE  # drops that message and counts it
                starts[link] = q
                q += size
        for link in range(2):
            if due[link]:
                due_ids(tables[link:link + 1], now, tick_us, ids[link])
                c = counts[link]
                r = rec[n_rec]
                r.link, r.tick, r.start, r.count = link, t, starts[link], c
                r.stop = starts[link] + (ends[link, c - 1] if c else 0)
                r.ids[:c] = ids[link, :c]
                r.ends[:c] = ends[link, :c]
                p.seq[link] = (p.seq[link] + c) & 0xFF
                n_rec += 1
        pos = q
    return t, n_rec, DONE
