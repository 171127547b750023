"""One station per vehicle (sitl/mavlink/admission.py): the holder's address, how long a
silent holder keeps the vehicle, operators and TCP peers."""

from __future__ import annotations

from sitl.mavlink.admission import HOLD_S, TELL_EVERY_S, Admission

STATION = (245, 190)
A, B = ("10.0.0.1", 14540), ("10.0.0.2", 14540)


def test_a_realtime_holder_keeps_the_vehicle_until_silent_for_hold_s():
    adm = Admission(STATION)
    assert adm.hold(A, *STATION, now=0.0) and adm.holds(A, 0.0)
    assert not adm.hold(B, *STATION, now=HOLD_S)  # A heard HOLD_S ago: still A's
    assert adm.hold(A, *STATION, now=HOLD_S)  # A again: its hold goes on from here
    assert not adm.hold(B, *STATION, now=2 * HOLD_S)
    assert adm.hold(B, *STATION, now=2 * HOLD_S + 0.01)  # A silent past HOLD_S: B takes it
    assert adm.holds(B, 2 * HOLD_S + 0.01) and not adm.holds(A, 2 * HOLD_S + 0.01)


def test_a_lockstep_holder_keeps_the_vehicle_however_long_it_is_silent():
    adm = Admission(STATION, hold_s=None)
    assert adm.hold(A, *STATION, now=0.0)
    assert not adm.hold(B, *STATION, now=1e6)
    assert adm.holds(A, 1e6)


def test_a_refused_station_is_told_the_holder_at_most_every_tell_every_s():
    adm = Admission(STATION)
    adm.hold(A, *STATION, now=0.0)
    assert adm.refuse_held(B, 0.0) == "held by station 245:190 at 10.0.0.1:14540"
    assert adm.refuse_held(B, TELL_EVERY_S / 2) is None  # counted, not told again
    assert adm.refuse_held(B, TELL_EVERY_S) is not None
    assert adm.held_refused == 3


def test_a_tcp_peer_and_operators_are_never_held_off():
    adm = Admission(STATION, [(255, 190)])
    assert adm.hold(A, *STATION, now=0.0)
    assert adm.hold(None, *STATION, now=0.0)  # a TCP link: one peer, no address
    assert not adm.is_station(255, 190) and adm.allows(255, 190)
