"""The one table of every numba kernel of ``common``, ``sitl`` and ``gcs``: which roles call
it and which sample calls compile it; :func:`warm` compiles (or loads) every kernel of a role
from it.

A role is the set of kernels one part of a run calls: ``vehicle`` (a ``qswarm sitl``
process), ``face`` (a firmware face process, :mod:`sitl.faces`), ``station`` (a ground
station's links and agents), ``engine`` (the in-process engine) and ``metrics`` (the run
folder's). :data:`KERNELS` maps each kernel
(``module.name``) to its roles, and for each role to the sample call (``module:function``)
that compiles it there: directly, or through the kernels that call it. A sample call calls
kernels with the argument types of their real calls (a kernel called from Python with an
integer and from a kernel with a float compiles twice: both are in the sample), so that a
warmed role compiles nothing during a flight. The vehicle's and the face's sample calls are
here; the other roles' are in :mod:`gcs.warmups` and are named here by string only, so a
vehicle never imports :mod:`gcs`. A unit test checks that every kernel of both packages is in
the table, and an integration test that a warmed cache does not grow during flights.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

VEHICLE, FACE, STATION, ENGINE, METRICS = "vehicle", "face", "station", "engine", "metrics"
#: every role, in the order ``qswarm warm`` warms
ROLES = (VEHICLE, FACE, STATION, ENGINE, METRICS)


def vehicle_model(res=None) -> None:
    """The vehicle's stepping: dynamics, inner loop, the tick clearance, one physics step
    with no thrust (a vehicle disarmed in the air falls)."""
    import numpy as np

    from sitl.model.dynamics import hover_state, rk4_step
    from sitl.model.params import load_vehicle
    from sitl.model.stepping import advance
    from sitl.vehicle import kernels

    cfg = load_vehicle()
    s, air = hover_state()[None, :].copy(), cfg.airframe.as_array()
    advance(s, np.zeros((1, 10)), air, cfg.inner_loop.as_array(), 1e-3, 2, 1)
    kernels.clear_ticks(s[0], 2, np.zeros(kernels.CLEAR_SIZE), False)
    rk4_step(s[0], np.zeros(4), air, cfg.rates.physics_dt_s)


def vehicle_telemetry(res=None) -> None:
    """The vehicle's telemetry: the stream schedules (from Python with the integer sim time
    in us, from the stretch runner with a float), the hot frames, the stretch runner."""
    import numpy as np

    from sitl.mavlink import fastpath, streams, stretches
    from sitl.mavlink.hotframes import GEO, HOT_IDS, OUT_SIZE, pack_hot
    from sitl.model.dynamics import hover_state
    from sitl.model.params import load_vehicle
    from sitl.vehicle import kernels

    cfg = load_vehicle()
    s = hover_state()[None, :].copy()
    sp, air, gains = np.zeros((1, 10)), cfg.airframe.as_array(), cfg.inner_loop.as_array()
    ids = np.array(sorted(HOT_IDS))
    geo = np.ones(1, GEO)
    pack_hot(np.empty(OUT_SIZE, np.uint8), np.empty(len(ids), np.int64), ids, len(ids), s[0],
             0, geo, 0, 0, 1, 1)
    tables = np.zeros(2, streams.SCHEDULE)
    streams.StreamSchedule(streams.API, 1000.0, tables[:1]).due(0)  # (TickRunner's call)
    _, run, rec, out, _ = fastpath.buffers()
    stretches.run_stretches(s, sp, np.zeros(10), air, gains, np.zeros(kernels.CLEAR_SIZE),
                            run, geo, tables, out, rec)
    stretches.stretch_end(np.inf, 0.0, 0, 1)


def vehicle_link(res=None) -> None:
    """The vehicle's MAVLink: the fast serve loop, reading, framing and scanning datagrams,
    setpoints and the lockstep grant."""
    import numpy as np
    from pymavlink.dialects.v20 import common as mavlink

    from common.mavlink import framing, scan
    from common.mavlink.signatures import SIGN, STREAM
    from sitl.mavlink import fastpath, streams
    from sitl.mavlink.commands import grant_ticks
    from sitl.mavlink.hotframes import GEO
    from sitl.mavlink.setpoints import decode_target, to_enu
    from sitl.model.dynamics import hover_state
    from sitl.model.params import load_vehicle
    from sitl.vehicle import kernels

    cfg = load_vehicle()
    s = hover_state()[None, :].copy()
    sp, air, gains = np.zeros((1, 10)), cfg.airframe.as_array(), cfg.inner_loop.as_array()
    serve, run, rec, out, api_last = fastpath.buffers()
    signs, table = np.zeros(2, SIGN), np.zeros(1, STREAM)  # (MavlinkServer's, its StreamTable's)
    fastpath.read_standard(np.frombuffer(bytes(12), np.uint8), 1, serve, signs, table)
    ob = np.zeros(kernels.OB_SIZE)
    serve[0]["fd"] = -1  # (no socket: it returns at once)
    fastpath.serve_loop(serve, run, rec, out, api_last, ob, s, sp, air, gains,
                        np.zeros(kernels.CLEAR_SIZE), np.ones(1, GEO),
                        np.zeros(2, streams.SCHEDULE), signs, table)
    decode_target(0, np.zeros(11), np.zeros(11))
    to_enu(np.zeros(11))
    kernels.offboard_row(np.zeros(11), np.zeros(10))
    kernels.store_offboard(ob, np.zeros(11))
    kernels.row_ref_vel(ob)
    grant_ticks(0.0, 0.0, 0.0, 0)
    framing.install_fast_pack(mavlink.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 3)).pack(
        mavlink.MAVLink(None))
    framing.frame_ack(np.zeros(framing.MAX_FRAME, np.uint8), 0, 0, 0, 0, 0, 0, 0, 1, 1)
    frames = scan.frames_for(0)
    for datagram in (np.zeros(12, np.uint8), np.frombuffer(bytes(12), np.uint8)):
        scan.scan(datagram, scan.table(()), frames)  # (writable, read-only)


def face_rotors(res=None) -> None:
    """A firmware face's physics: the rotors and the physics step they drive."""
    import numpy as np

    from sitl.model.dynamics import hover_state
    from sitl.model.params import load_vehicle
    from sitl.model.rotors import fly

    cfg = load_vehicle()
    fly(hover_state(), np.zeros(4), np.zeros(4), cfg.rotors.as_array(),
        cfg.airframe.as_array(), cfg.rates.physics_dt_s, 1)


_MODEL = "sitl.warmups:vehicle_model"
_ROTORS = "sitl.warmups:face_rotors"
_TELEMETRY = "sitl.warmups:vehicle_telemetry"
_LINK = "sitl.warmups:vehicle_link"
_LINKS = "gcs.warmups:station_links"
_AGENTS = "gcs.warmups:station_agents"
_ENGINE = "gcs.warmups:engine"
_METRICS = "gcs.warmups:metrics"

#: kernel (``module.name``) -> {role: the sample call that compiles it for that role}; no
#: role: no part of a run calls it (the library's and the tests' own calls, e.g. the APF
#: potentials; it compiles where they call it)
KERNELS: dict[str, dict[str, str]] = {
    "gcs.guidance.apf._array": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.apf._attraction": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.apf._escape_force": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.apf._minus": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.apf._obstacle_force": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.apf._obstacle_rho": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.apf._pair_rho": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.apf._repulsion": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.apf._vehicle_force": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.apf._xyz": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.apf.add_pair_force": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.apf.attractive_force": {},
    "gcs.guidance.apf.attractive_potential": {},
    "gcs.guidance.apf.constants": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.apf.escape_force": {},
    "gcs.guidance.apf.goal_terms": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.apf.obstacle_force": {},
    "gcs.guidance.apf.obstacle_potential": {},
    "gcs.guidance.apf.position_reference": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.apf.reference": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.apf.row3": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.apf.vehicle_force": {},
    "gcs.guidance.apf.vehicle_potential": {},
    "gcs.guidance.envelope._finite3": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.envelope._shorten": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.envelope._within": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.envelope.bounded_setpoint": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.envelope.bounded_step": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.formation.guidance_points": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.keeping._capped": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.keeping._norm3": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.keeping.leader_probe": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.keeping.setpoint_of": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.keeping.xy_scale": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.keeping.xy_scales": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.neighbours._cell_keys": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.neighbours._grid_neighbours": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.neighbours._reference_of": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.neighbours.position_references": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.outer_loop._leader_course": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.outer_loop._rotation": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.outer_loop.may_arrive": {ENGINE: _ENGINE},
    "gcs.guidance.outer_loop._blocked": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.outer_loop._keep_out": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.outer_loop._put": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.outer_loop._vector": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.outer_loop.tick_setpoints": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.guidance.outer_loop.update_phases": {STATION: _AGENTS, ENGINE: _ENGINE},
    "gcs.mavlink.exchange.next_answer": {STATION: _LINKS},
    "gcs.mavlink.exchange.send_datagrams": {STATION: _LINKS},
    "gcs.mavlink.wire._frame_grant": {STATION: _LINKS},
    "gcs.mavlink.wire._signed_answer": {STATION: _LINKS},
    "gcs.mavlink.wire._frame_setpoint": {STATION: _LINKS},
    "gcs.mavlink.wire.frame_datagram": {STATION: _LINKS},
    "gcs.mavlink.wire.ned_rows": {STATION: _LINKS},
    "gcs.mavlink.wire.scan_answer": {STATION: _LINKS},
    "gcs.mavlink.wire.setpoint_ned": {STATION: _LINKS},
    "gcs.sim.engine._fly_ticks": {ENGINE: _ENGINE},
    "gcs.sim.engine._step": {ENGINE: _ENGINE},
    "gcs.sim.metrics._close_pairs": {METRICS: _METRICS},
    "gcs.sim.metrics.obstacle_clearances": {METRICS: _METRICS},
    "gcs.sim.metrics.separations": {METRICS: _METRICS},
    "sitl.mavlink.commands.grant_ticks": {VEHICLE: _LINK},
    "sitl.mavlink.fastpath._fits": {VEHICLE: _LINK},
    "sitl.mavlink.fastpath._from_holder": {VEHICLE: _LINK},
    "sitl.mavlink.fastpath._log": {VEHICLE: _LINK},
    "sitl.mavlink.fastpath._now_ns": {VEHICLE: _LINK},
    "sitl.mavlink.fastpath._signed_pair": {VEHICLE: _LINK},
    "sitl.mavlink.fastpath.read_standard": {VEHICLE: _LINK},
    "sitl.mavlink.fastpath.serve_loop": {VEHICLE: _LINK},
    "sitl.mavlink.fastpath.serve_standard": {VEHICLE: _LINK},
    "common.mavlink.framing._crc_byte": {VEHICLE: _TELEMETRY, STATION: _LINKS},
    "common.mavlink.framing.crc16": {VEHICLE: _TELEMETRY, STATION: _LINKS},
    "common.mavlink.framing.frame_ack": {VEHICLE: _LINK},
    "common.mavlink.framing.frame_payload": {VEHICLE: _TELEMETRY, STATION: _LINKS},
    "common.mavlink.framing.put_float32": {VEHICLE: _TELEMETRY, STATION: _LINKS},
    "common.mavlink.framing.put_int": {VEHICLE: _TELEMETRY},
    "sitl.mavlink.hotframes._frame": {VEHICLE: _TELEMETRY},
    "sitl.mavlink.hotframes._gpi": {VEHICLE: _TELEMETRY},
    "sitl.mavlink.hotframes._hud": {VEHICLE: _TELEMETRY},
    "sitl.mavlink.hotframes._i16": {VEHICLE: _TELEMETRY},
    "sitl.mavlink.hotframes._round_i32": {VEHICLE: _TELEMETRY},
    "sitl.mavlink.hotframes._values": {VEHICLE: _TELEMETRY},
    "sitl.mavlink.hotframes._yaw_enu": {VEHICLE: _TELEMETRY},
    "sitl.mavlink.hotframes.pack_hot": {VEHICLE: _TELEMETRY},
    "common.mavlink.scan.entry": {VEHICLE: _LINK, STATION: _LINKS},
    "common.mavlink.scan.payload": {VEHICLE: _LINK, STATION: _LINKS},
    "common.mavlink.scan.scan": {VEHICLE: _LINK, STATION: _LINKS},
    "sitl.mavlink.setpoints.decode_target": {VEHICLE: _LINK},
    "common.mavlink.signatures._compress": {VEHICLE: _LINK, STATION: _LINKS},
    "common.mavlink.signatures._rotr": {VEHICLE: _LINK, STATION: _LINKS},
    "common.mavlink.signatures.accept_frames": {VEHICLE: _LINK, STATION: _LINKS},
    "common.mavlink.signatures.check_frame": {VEHICLE: _LINK, STATION: _LINKS},
    "common.mavlink.signatures.sha256": {VEHICLE: _LINK, STATION: _LINKS},
    "common.mavlink.signatures.sign_frame": {VEHICLE: _LINK, STATION: _LINKS},
    "common.mavlink.signatures.signature": {VEHICLE: _LINK, STATION: _LINKS},
    "common.mavlink.signatures.stream_of": {VEHICLE: _LINK, STATION: _LINKS},
    "common.mavlink.signatures.stream_row": {VEHICLE: _LINK, STATION: _LINKS},
    "sitl.mavlink.setpoints.to_enu": {VEHICLE: _LINK},
    "sitl.mavlink.streams.due_ids": {VEHICLE: _TELEMETRY},
    "sitl.mavlink.streams.first_due_tick": {VEHICLE: _TELEMETRY},
    "sitl.mavlink.streams.peek_due": {VEHICLE: _TELEMETRY},
    "sitl.mavlink.streams.set_next": {VEHICLE: _TELEMETRY},
    "sitl.mavlink.stretches._all_hot": {VEHICLE: _TELEMETRY},
    "sitl.mavlink.stretches.run_stretches": {VEHICLE: _TELEMETRY},
    "sitl.mavlink.stretches.stretch_end": {VEHICLE: _TELEMETRY},
    "sitl.model.control._fmod": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.control._limit_along": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.control._mod_two_pi": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.control._ramp": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.control.altitude_thrust": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.control.attitude_inputs": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.control.control_inputs": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.control.cruise_governor": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.control.fuzzy_memberships": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.control.fuzzy_output": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.control.heading_error": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.control.inner_loop": {},
    "sitl.model.control.tilt_references": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.dynamics._rk4_sum": {VEHICLE: _MODEL, FACE: _ROTORS, ENGINE: _ENGINE},
    "sitl.model.dynamics._stage": {VEHICLE: _MODEL, FACE: _ROTORS, ENGINE: _ENGINE},
    "sitl.model.dynamics.apply_ground": {VEHICLE: _MODEL, FACE: _ROTORS, ENGINE: _ENGINE},
    "sitl.model.dynamics.as_tuple": {VEHICLE: _MODEL, FACE: _ROTORS},
    "sitl.model.dynamics.attitude_terms": {},
    "sitl.model.dynamics.derivative": {},
    "sitl.model.dynamics.euler_rates": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.dynamics.heading": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.dynamics.input_terms": {VEHICLE: _MODEL, FACE: _ROTORS, ENGINE: _ENGINE},
    "sitl.model.dynamics.on_floor": {VEHICLE: _MODEL, FACE: _ROTORS, ENGINE: _ENGINE},
    "sitl.model.dynamics.rates": {VEHICLE: _MODEL, FACE: _ROTORS, ENGINE: _ENGINE},
    "sitl.model.dynamics.rk4": {VEHICLE: _MODEL, FACE: _ROTORS, ENGINE: _ENGINE},
    "sitl.model.dynamics.rk4_step": {VEHICLE: _MODEL, FACE: _ROTORS},
    "sitl.model.rotors.fly": {FACE: _ROTORS},
    "sitl.model.rotors.rotor_inputs": {FACE: _ROTORS},
    "sitl.model.rotors.spin_up": {FACE: _ROTORS},
    "sitl.model.dynamics.tilt_terms": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.stepping._advance_block": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.stepping._air": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.stepping._control_tick": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.stepping._gains": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.stepping._input": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.stepping._physics_step": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.stepping._put_input": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.stepping._put_state": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.stepping._setpoint": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.stepping._state": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.stepping.advance": {VEHICLE: _MODEL, ENGINE: _ENGINE},
    "sitl.model.stepping.advance_parallel": {ENGINE: _ENGINE},
    "sitl.vehicle.kernels.clear_ticks": {VEHICLE: _MODEL},
    "sitl.vehicle.kernels.offboard_row": {VEHICLE: _LINK},
    "sitl.vehicle.kernels.row_ref_vel": {VEHICLE: _LINK},
    "sitl.vehicle.kernels.store_offboard": {VEHICLE: _LINK},
}


def samples(role: str) -> list[str]:
    """The sample calls (``module:function``) of ``role``'s kernels, each once, in table
    order."""
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r} (one of {', '.join(ROLES)})")
    return list(dict.fromkeys(roles[role] for roles in KERNELS.values() if role in roles))


def warm(role: str, res=None) -> None:
    """Compile (or load from the cache) every kernel of ``role`` by its sample calls; ``res``:
    the :class:`gcs.sim.scenario.ResolvedScenario` the command flies, for the roles whose
    sample calls build a ground station or an engine from one (default: the paper's case I;
    the kernels' argument types do not depend on it)."""
    for target in samples(role):
        _resolve(target)(res)


def _resolve(target: str) -> Callable[..., object]:
    module, _, name = target.partition(":")
    return getattr(importlib.import_module(module), name)
