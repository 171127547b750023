"""Who is still in the formation: lost vehicles, the re-parented tree, the leader policy.

A vehicle is **lost** when its owner declares it so on the bus (a state with the ``LOST``
flag: its station saw its process die or its link fall silent, :mod:`gcs.station.watch`) or
when its owner session's liveliness token is gone (the station that flew it died). Every
station applies a loss at the tick of the state that announced it (lockstep: the tick every
station waits for; realtime: the tick it saw it), so stations that see the same losses fly
the same tree.

The survivors fly the formation re-parented by :func:`gcs.guidance.formation.reparent`: a lost
vehicle's followers take its guide, with composed offsets (they keep their places); a lost
vehicle leaves the guidance route and the APF (its last state is no longer where it is).
:meth:`Membership.loop` is the outer loop of the survivors: an
:class:`gcs.guidance.outer_loop.OuterLoop` whose rows are the survivors, the (new) leader
first. If the leader is lost, :data:`LEADER_POLICIES` say what the survivors do:
``continue`` (the next vehicle in the tree leads to the target), ``hold`` (every survivor holds
where it is until the run ends) or ``land`` (every survivor lands and the run ends).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.guidance.formation import Survivors, reparent
from gcs.guidance.outer_loop import OuterLoop

LEADER_POLICIES = ("continue", "hold", "land")  #: ``--on-leader-lost``


@dataclass(frozen=True)
class Loss:
    """One lost vehicle, as ``summary.json`` lists it."""

    sysid: int
    t_s: float  #: sim time of the tick the loss took effect [s]
    cause: str  #: e.g. "process exited (code -9)", "no telemetry for 1.0 s", "bus liveliness"

    def as_dict(self) -> dict:
        return {"sysid": self.sysid, "t_s": self.t_s, "cause": self.cause}


class Membership:
    """The lost vehicles of a run and the outer loop of the others.

    ``base``: the full formation's outer loop; ``sysids``: every vehicle's system id in
    scenario order (original index ``i`` is ``sysids[i]``).
    """

    def __init__(self, base: OuterLoop, sysids: list[int], policy: str = "continue") -> None:
        if policy not in LEADER_POLICIES:
            raise ValueError(f"leader policy is one of {LEADER_POLICIES}, got {policy!r}")
        self.base, self.sysids, self.policy = base, list(sysids), policy
        self.losses: list[Loss] = []
        self.leader_lost = False
        self._index = {s: i for i, s in enumerate(self.sysids)}
        self.survivors = Survivors(tuple(range(len(sysids))), base.guides, base.offsets,
                                   base.formation_distances)
        self._loop = base

    @property
    def lost(self) -> frozenset[int]:
        """System ids of the lost vehicles."""
        return frozenset(loss.sysid for loss in self.losses)

    @property
    def rows(self) -> tuple[int, ...]:
        """Original indices of the survivors, in their rows (the leader first)."""
        return self.survivors.rows

    @property
    def row_sysids(self) -> list[int]:
        return [self.sysids[i] for i in self.rows]

    def index(self, sysid: int) -> int:
        """The original index of vehicle ``sysid``."""
        return self._index[sysid]

    def loop(self) -> OuterLoop:
        """The outer loop of the survivors (the base one while nobody is lost)."""
        return self._loop

    def lose(self, losses: list[Loss]) -> list[Loss]:
        """Take ``losses`` (in sysid order; vehicles already lost are skipped); the new ones.

        Re-parents the survivors (:func:`gcs.guidance.formation.reparent`); raises ValueError
        when nobody is left."""
        new = [loss for loss in sorted(losses, key=lambda x: x.sysid)
               if loss.sysid in self._index and loss.sysid not in self.lost]
        if not new:
            return []
        self.losses += new
        if any(self._index[loss.sysid] == 0 for loss in new):
            self.leader_lost = True
        lost = frozenset(self._index[s] for s in self.lost)
        base = self.base
        self.survivors = reparent(base.guides, base.offsets, lost)
        rows = list(self.survivors.rows)
        self._loop = base._replace(
            guides=self.survivors.guides,
            offsets=np.ascontiguousarray(self.survivors.offsets),
            formation_distances=np.ascontiguousarray(self.survivors.distances),
            takeoff=np.ascontiguousarray(base.takeoff[rows]),
        )
        return new

    def summary(self) -> dict:
        """``summary.json``'s ``lost_vehicles`` and the leader policy (when one applied)."""
        out: dict = {"lost_vehicles": [loss.as_dict() for loss in self.losses]}
        if self.leader_lost:
            out["leader_lost_policy"] = self.policy
            out["leader_sysid"] = self.sysids[self.rows[0]]
        return out
