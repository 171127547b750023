"""The rules behind the fault handling, without processes: which bus states the guard lets
in, the re-parented formation, the members of a run and the scenario's obstacle check."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from common.errors import ConfigError
from gcs.bus.codec import VehicleState
from gcs.bus.guard import MAX_SEQ_JUMP, RESYNC_AFTER, ZID_SIZE, StateGuard, attachment, zid_bytes
from gcs.bus.keys import SigningKey
from gcs.guidance.formation import reparent
from gcs.guidance.outer_loop import FORMATION, OuterLoop, obstacle_fields, tick_setpoints
from gcs.sim.scenario import load_scenario
from gcs.station.membership import Loss, Membership
from sitl.model.control import SP_VX

KEY = "qswarm/t/vehicle/1/state"
OWNER, OTHER = zid_bytes("ab12"), zid_bytes("cd34")
#: the owner's key and another station's (a member of the swarm with a key of its own)
OWNER_KEY, OTHER_KEY = SigningKey(b"o" * 32), SigningKey(b"x" * 32)
GUIDES = np.array([-1, 0, 0, 1, 2])  # the V: 2, 3 follow 1; 4 follows 2; 5 follows 3
OFFSETS = np.array([[0, 0, 0], [-4, -8, 0], [-8, -4, 0], [-4, -8, 0], [-8, -4, 0]], float)


def state(seq: int, x: float = 0.0, t: float | None = None, vx: float = 0.0) -> VehicleState:
    return VehicleState(1, seq, seq * 0.1 if t is None else t, x, 0.0, 2.0, vx, 0.0, 0.0, 0.0)


def offer(guard: StateGuard, st: VehicleState, now: float, sender: bytes = OWNER,
          key: SigningKey = OWNER_KEY) -> bool:
    payload = st.encode()
    return guard.check(st, KEY, payload, attachment(KEY, payload, sender, key), now)


def owned(pinned=None) -> StateGuard:
    """A guard that has seen the owner's token for vehicle 1."""
    guard = StateGuard(pinned)
    guard.token(1, OWNER, OWNER_KEY.public, True)
    return guard


def test_the_guard_takes_states_only_from_the_owner_in_sequence_and_possible():
    guard = StateGuard()
    assert not offer(guard, state(1), 0.0)  # no token seen: unowned
    guard.token(1, OWNER, OWNER_KEY.public, True)
    guard.token(1, OTHER, OTHER_KEY.public, True)  # a second claimant does not own it
    assert offer(guard, state(1), 0.0)
    assert not offer(guard, state(2, x=0.1), 0.1, sender=OTHER, key=OTHER_KEY)  # foreign
    assert not offer(guard, state(1), 0.1)  # old
    assert not offer(guard, state(2 + 10 * MAX_SEQ_JUMP, x=0.1), 0.1)  # seq_jump
    assert not offer(guard, state(2, x=500.0), 0.1)  # a 500 m jump in 0.1 s: physics
    assert not offer(guard, state(2, x=math.nan), 0.1)  # NaN: physics
    assert not offer(guard, state(2, vx=90.0), 0.1)  # faster than the bound: physics
    assert offer(guard, state(2, x=0.5), 0.1)
    assert offer(guard, state(3 + MAX_SEQ_JUMP, x=0.5), 1.1)  # back after a silent second
    assert guard.dropped == {"unowned": 1, "foreign": 1, "signature": 0, "old": 1,
                             "seq_jump": 1, "physics": 3, "resync": 0}


def test_a_new_owner_starts_again_from_any_sequence_number():
    guard = owned()
    assert offer(guard, state(1000), 0.0)
    assert guard.token(1, OWNER, OWNER_KEY.public, False) is True  # the owner's token went
    assert guard.token(1, OTHER, OWNER_KEY.public, True) is True  # a restarted station
    assert offer(guard, state(0, t=100.0), 0.5, sender=OTHER)
    assert guard.owner(1) == OTHER


def test_a_session_that_comes_back_goes_on_in_sequence():
    """The owner's token went and came back with the same session (a restarted router): its
    old states are still old."""
    guard = owned()
    assert offer(guard, state(1000), 0.0)
    guard.token(1, OWNER, OWNER_KEY.public, False)
    assert guard.token(1, OWNER, OWNER_KEY.public, True) is True
    assert not offer(guard, state(999), 1.0)  # a replay of its own earlier state
    assert offer(guard, state(1001), 1.0)
    assert guard.dropped["old"] == 1


def test_a_consistent_run_of_dropped_states_resynchronises_and_forgeries_never_do():
    guard = owned()
    assert offer(guard, state(1, t=0.0), 0.0)
    # the owner's count jumped ahead at once (a lockstep station far ahead): out of sequence,
    # but consistent among themselves; accepted after RESYNC_AFTER of them
    jump = 10 * MAX_SEQ_JUMP
    accepted = [offer(guard, state(jump + k, t=1.0 + k * 0.001), k * 0.001) for k in range(40)]
    assert accepted.index(True) == RESYNC_AFTER - 1 and guard.dropped["resync"] == 1
    forged = [offer(guard, state(10**6 + k), 5.0, sender=OTHER, key=OTHER_KEY)
              for k in range(100)]
    assert not any(forged) and guard.dropped["foreign"] == 100
    copied = [offer(guard, state(2 * 10**6 + k), 5.0, key=OTHER_KEY) for k in range(100)]
    assert not any(copied) and guard.dropped["signature"] == 100


def test_a_replayed_run_of_the_owners_own_states_never_resynchronises():
    """Old states validly signed by the owner, replayed in order: old, every one, however
    many (a replay is consistent among itself, so the resync rule must not take it)."""
    guard = owned()
    captured = [state(k, x=0.01 * k) for k in range(1, 60)]
    assert all(offer(guard, st, st.t_s) for st in captured)
    replayed = [offer(guard, st, 10.0 + st.t_s) for st in captured]
    assert not any(replayed)
    assert guard.dropped["old"] == len(captured) and guard.dropped["resync"] == 0


def test_a_state_asked_for_by_number_needs_the_owners_signature_alone():
    """An answer to a query for state k (older than the last accepted one) skips the
    sequence rule, not the source or physics rules."""
    guard = owned()
    assert offer(guard, state(5), 0.0)

    def asked(st: VehicleState, sender: bytes = OWNER, key: SigningKey = OWNER_KEY) -> bool:
        payload = st.encode()
        return guard.check_asked(st, KEY, payload, attachment(KEY, payload, sender, key))

    assert asked(state(3))
    assert not asked(state(3), sender=OTHER, key=OTHER_KEY)  # foreign
    assert not asked(state(3), key=OTHER_KEY)  # signed by another key
    assert not asked(state(3, vx=90.0))  # faster than the bound
    assert guard.dropped == {"unowned": 0, "foreign": 1, "signature": 1, "old": 0,
                             "seq_jump": 0, "physics": 1, "resync": 0}
    assert not offer(guard, state(3), 1.0)  # the record did not move: still old


def test_the_guard_drops_a_bad_missing_or_copied_signature():
    guard = owned()
    payload = state(1).encode()
    assert not guard.check(state(1), KEY, payload, OWNER, 0.0)  # no signature
    assert not offer(guard, state(1), 0.0, key=OTHER_KEY)  # another station's key
    good = attachment(KEY, payload, OWNER, OWNER_KEY)
    assert not guard.check(state(2), KEY, state(2).encode(), good, 0.0)  # copied: seq + 1
    assert not guard.check(state(1), KEY.replace("/1/", "/2/"), payload, good, 0.0)
    assert guard.check(state(1), KEY, payload, good, 0.0)
    assert guard.dropped["signature"] == 4 and len(good) == ZID_SIZE + 64


def test_a_pinned_guard_ignores_claims_with_another_stations_key():
    """With a station layout, a token whose key is not the vehicle's station's owns nothing:
    the forger's states stay unowned even when it claims the vehicle first; the real
    station's token then owns it."""
    guard = StateGuard({1: OWNER_KEY.public})
    assert guard.token(1, OTHER, OTHER_KEY.public, True) is False
    assert guard.owner(1) is None
    assert not offer(guard, state(1), 0.0, sender=OTHER, key=OTHER_KEY)  # unowned
    guard.token(1, OWNER, OWNER_KEY.public, True)
    assert not offer(guard, state(2), 0.0, sender=OTHER, key=OTHER_KEY)  # foreign
    assert offer(guard, state(3), 0.0)
    assert guard.dropped["unowned"] == 1 and guard.dropped["foreign"] == 1


def test_a_lost_vehicles_followers_take_its_guide_and_keep_their_places():
    survivors = reparent(GUIDES, OFFSETS, {2})  # vehicle 3 lost
    assert survivors.rows == (0, 1, 3, 4)
    assert survivors.guides.tolist() == [-1, 0, 1, 0]  # 5 follows the leader now
    np.testing.assert_array_equal(survivors.offsets[3], OFFSETS[4] + OFFSETS[2])
    np.testing.assert_array_equal(survivors.offsets[2], OFFSETS[3])  # 4 unchanged


def test_a_lost_leader_is_replaced_by_the_next_vehicle_of_the_tree():
    survivors = reparent(GUIDES, OFFSETS, {0})
    assert survivors.rows[0] == 1
    ideal = np.array([[0, 0, 0], [-4, -8, 0], [-8, -4, 0], [-8, -16, 0], [-16, -8, 0]], float)
    for r, i in enumerate(survivors.rows[1:], start=1):  # every survivor at its ideal place
        guide = survivors.rows[survivors.guides[r]]
        np.testing.assert_allclose(ideal[guide] + survivors.offsets[r], ideal[i])
    with pytest.raises(ValueError, match="every vehicle"):
        reparent(GUIDES, OFFSETS, set(range(5)))


def test_membership_re_parents_and_records_the_leader_policy():
    res = load_scenario("case1_big_obstacle")
    members = Membership(res, OuterLoop.from_scenario(res), [1, 2, 3, 4, 5], "land")
    assert members.lose([Loss(3, 30.0, "process exited (code -9)")])[0].sysid == 3
    assert members.lose([Loss(3, 31.0, "again")]) == []  # once only
    assert members.row_sysids == [1, 2, 4, 5] and not members.leader_lost
    members.lose([Loss(1, 40.0, "bus liveliness lost")])
    summary = members.summary()
    assert summary["leader_lost_policy"] == "land" and summary["leader_sysid"] == 2
    assert [loss["sysid"] for loss in summary["lost_vehicles"]] == [3, 1]
    with pytest.raises(ValueError, match="leader policy"):
        Membership(res, OuterLoop.from_scenario(res), [1, 2, 3, 4, 5], "panic")


@pytest.mark.parametrize(("override", "key"), [
    ("obstacles=[{x_m: 1.0, y_m: 1.0, height_m: 50.0, radius_m: 5.0}]", "starts_m[0]"),
    ("mission.target_m=[200.0, 200.0, 30.0]", "mission.target_m"),
])
def test_a_start_or_target_inside_an_obstacle_is_a_config_error_naming_the_key(override, key):
    with pytest.raises(ConfigError, match=re.escape(key)):
        load_scenario("case1_big_obstacle", [override])


def test_a_flight_without_a_tick_still_leaves_a_summary(tmp_path) -> None:
    """Every own vehicle lost before the first tick: summary.json says so (completed false,
    a reason) instead of the metrics failing on an empty trajectory."""
    import json

    import numpy as np

    from gcs.sim.engine import Flight
    from gcs.sim.run_folder import write_run
    from gcs.sim.scenario import load_scenario

    res = load_scenario("case1_big_obstacle")
    n = res.n_vehicles
    empty = Flight(np.zeros(0), np.zeros((0, n, 13)), np.zeros((0, n, 3)), np.zeros((0, n, 3)),
                   np.zeros((0, n), np.int64), np.zeros(1), False, None, 1.0)
    result = write_run(tmp_path / "run", res, empty, "gcs", plots=False)
    written = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert written == result
    assert written["completed"] is False and written["reason"] == "no tick flown"
    assert written["sim_time_s"] == 0.0 and written["reached_target"] is False


def test_a_held_vehicle_leaves_the_formation_as_an_obstacle_and_rejoins():
    """Vehicle 3 held at (100, 100, 30): the others fly on re-parented (5 follows the
    leader), with a cylinder of ``mission.held_radius_m`` there up to 2 m above it, which the
    leader flying at it turns away from; moved once 3 is more than 1 m from it; 3 handed
    back: the full formation's loop again, the hold in the summary. A follower whose guidance
    point lies on the held vehicle waits outside it."""
    res = load_scenario("case1_big_obstacle")
    base = OuterLoop.from_scenario(res)
    members = Membership(res, base, [1, 2, 3, 4, 5])
    assert members.hold(3, 20.0, (100.0, 100.0, 30.0))
    assert members.row_sysids == [1, 2, 4, 5] and members.loop().guides.tolist() == [-1, 0, 1, 0]
    loop = members.loop()
    np.testing.assert_array_equal(loop.obstacles[1], [100.0, 100.0, 32.0, 2.0])
    np.testing.assert_array_equal(loop.obstacles[:1], base.obstacles)
    assert loop.rho0.shape == (2,) and loop.leader_obstacles.shape == (2, 4)
    assert not members.hold(3, 20.1, (100.5, 100.5, 30.0)) and members.loop() is loop
    assert members.hold(3, 20.2, (101.0, 100.5, 30.0))
    np.testing.assert_array_equal(members.loop().obstacles[1, :2], [101.0, 100.5])
    # the leader 10 m from the held vehicle, flying at it: turned away by its obstacle
    positions = np.array([[94.0, 94.0, 30.0], [97.0, 85.0, 30.0], [85.0, 97.0, 30.0],
                          [100.0, 76.0, 30.0]])
    velocities = np.tile([2.0, 2.0, 0.0], (4, 1))
    bare = members.loop()._replace(**obstacle_fields(res, base.obstacles))
    course = base.initial_course()

    def leader_setpoint(loop: OuterLoop) -> np.ndarray:
        rows, phases = np.array([0]), np.array([FORMATION])
        held = np.full((1, 3), np.nan)
        stale = np.zeros(len(positions), np.bool_)
        return tick_setpoints(loop, rows, positions, velocities, phases, course, stale,
                              held)[0][0]

    held_sp, bare_sp = leader_setpoint(members.loop()), leader_setpoint(bare)
    toward = members.loop().obstacles[1, :2] - positions[0, :2]
    assert held_sp[SP_VX:SP_VX + 2] @ toward < 0.0 < bare_sp[SP_VX:SP_VX + 2] @ toward
    # a follower whose guidance point lies on the held vehicle is drawn to the edge of its
    # obstacle grown by rho_uav on its own side, 6 m from it, not into it
    loop = members.loop()
    np.testing.assert_array_equal(loop.keep_out, [[101.0, 100.5, 32.0, 6.0]])
    centre = loop.keep_out[0, :3] - [0.0, 0.0, 2.0]
    positions[0] += centre - loop.guidance(positions, course)[1]  # 2's point on the centre
    positions[1] = centre - np.array([8.0, 0.0, 0.0])
    rows, phases = np.array([0, 1]), np.array([FORMATION, FORMATION])

    def follower_position_setpoint(loop: OuterLoop) -> np.ndarray:
        return tick_setpoints(loop, rows, positions, np.zeros_like(positions), phases, course,
                              np.zeros(len(positions), np.bool_), np.full((2, 3), np.nan))[0][1, :3]

    waits = follower_position_setpoint(loop)
    flies_in = follower_position_setpoint(loop._replace(keep_out=np.zeros((0, 4))))
    # (the follower is 8 m from it: the edge is 2 m ahead, its repulsion holds it there)
    assert np.linalg.norm(waits[:2] - centre[:2]) > 8.0, waits
    assert np.linalg.norm(flies_in[:2] - centre[:2]) < 8.0, flies_in
    assert members.release(3, 40.0) and not members.release(3, 41.0)
    assert members.row_sysids == [1, 2, 3, 4, 5] and members.loop() is base
    assert members.summary()["held_vehicles"] == [{"sysid": 3, "from_s": 20.0, "to_s": 40.0}]
