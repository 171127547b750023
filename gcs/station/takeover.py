"""What a station finds its vehicles doing when it starts, and what it does about it.

A station may start while its vehicles fly (the previous one died: they hold, then land) or
after they landed somewhere. :func:`survey` reads each own vehicle's telemetry (lockstep: a
0-tick grant brings it) and sorts it:

* **on the ground at its start** (within the scenario's ``start_tolerance_m``,
  :func:`gcs.mavlink.startup.at_start`): a fresh mission, flown as usual;
* **airborne and armed**: taken over where it is (:meth:`gcs.station.agent.Agent.start_mission`
  holds its position, no arming, no take-off, no return to the start);
* **on the ground away from its start** (farther than that): a mission was flown before, or
  its home/origin is wrong. Arming it needs ``--rearm`` or a yes on the terminal; it then
  takes off straight up where it stands (its start is moved there for this flight), never
  flying back. Without either, one line names every such vehicle and where it stands.

The scenario returned has each own vehicle's start where the flight begins from.
:func:`bring_up` is a station's whole start-up once its links are connected: readiness, the
starts, the survey, the agents and their take-off.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time

from gcs.guidance.outer_loop import OuterLoop
from gcs.mavlink.startup import Say, at_start, check_starts, say_stderr, start_miss, wait_ready
from gcs.sim.scenario import ResolvedScenario
from gcs.station.agent import Agent, start_all

#: wait this long for a vehicle's first position [s]
POSITION_TIMEOUT_S = 5.0


def position(link, lockstep: bool, timeout_s: float = POSITION_TIMEOUT_S) -> tuple | None:
    """The vehicle's position from its telemetry (ENU), None if none came within
    ``timeout_s`` (lockstep: after a 0-tick grant, which every lockstep vehicle answers with
    its telemetry)."""
    if lockstep:
        link.grant(0, timeout=timeout_s)
    end = time.monotonic() + timeout_s
    while True:
        pos = link.kinematics()[0]
        if all(math.isfinite(c) for c in pos):
            return pos
        if time.monotonic() >= end:
            return None
        link.poll(min(0.05, end - time.monotonic()))


def survey(res: ResolvedScenario, links: dict, lockstep: bool, rearm: bool,
           ask=None) -> ResolvedScenario:
    """Sort the own vehicles (``links``: sysid -> link) as the module docstring says; the
    scenario with the starts this flight begins from. A vehicle on the ground away from its
    start without ``rearm``: asked on a terminal (``ask``: the question -> yes; default
    :func:`input` when stdin is a terminal); the ones not allowed to fly from where they stand
    are named in one :class:`gcs.mavlink.errors.LinkError`
    (:func:`gcs.mavlink.startup.check_starts`)."""
    sc = res.scenario
    starts = [tuple(map(float, s)) for s in sc.starts_m]
    away, refused = [], []
    for sysid, link in sorted(links.items()):
        position(link, lockstep)
        start = starts[sysid - 1]
        if link.armed or at_start(link, start, sc.start_tolerance_m):
            continue  # airborne (taken over by its agent) or at its start
        question = (f"vehicle {sysid} is on the ground {start_miss(link, start):.0f} m from "
                    "its start: arm it and fly the mission from there?")
        (away if rearm or _yes(question, ask) else refused).append(sysid)
    check_starts([links[s] for s in refused], [starts[s - 1] for s in refused],
                 sc.start_tolerance_m)
    if not away:
        return res
    for sysid in away:
        pos = links[sysid].kinematics()[0]
        starts[sysid - 1] = (pos[0], pos[1], starts[sysid - 1][2])
    return dataclasses.replace(res, scenario=dataclasses.replace(sc, starts_m=tuple(starts)))


def bring_up(res: ResolvedScenario, links: dict, bus, *, lockstep: bool, rearm: bool = False,
             say: Say = say_stderr) -> tuple[ResolvedScenario, list[Agent]]:
    """Start the own vehicles (``links``: sysid -> connected link): wait until each can arm
    (:func:`gcs.mavlink.startup.wait_ready`), :func:`survey` them (each one on the ground
    stands at its start, or flies from where it stands with ``rearm``), and arm and take off
    one agent per vehicle (:func:`gcs.station.agent.start_all`). Returns the scenario with the
    starts this flight begins from and the started agents."""
    wait_ready(list(links.values()), say=say)
    res = survey(res, links, lockstep, rearm)
    loop = OuterLoop.from_scenario(res)
    agents = [Agent(loop, s - 1, s, link, bus, res.scenario.starts_m[s - 1])
              for s, link in sorted(links.items())]
    start_all(agents)
    taken = [agent.sysid for agent in agents if agent.taken_over]
    if taken:
        say(f"qswarm: taking over airborne vehicles {taken} where they are")
    return res, agents


def _yes(question: str, ask) -> bool:
    if ask is None:
        if not sys.stdin.isatty():
            return False
        ask = input
    answer = ask(f"qswarm: {question} [y/N] ")
    return answer.strip().lower() in ("y", "yes")
