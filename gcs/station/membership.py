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

A vehicle **held** by an operator (its owner's states carry the ``HELD`` flag: an operator
changed its mode, :mod:`gcs.station.watch`) leaves the formation as a lost one does, the
leader too (the next vehicle of the tree leads while it is held, whatever the leader policy),
but it stays where it is seen: every held vehicle is an obstacle for the others, a cylinder
of ``mission.held_radius_m`` standing on the ground up to ``mission.held_height_margin_m``
above it, moved when the vehicle is more than ``mission.held_moved_m`` from where it was put
(:meth:`Membership.hold`). A follower whose guidance point passes through that obstacle grown
by ``apf.rho_uav_m`` (the distance at which vehicles repel each other) waits at the grown
edge on its own side until its point is clear again (``OuterLoop.keep_out``): its place is
not flown into while the held vehicle stands in it. Released (its states without ``HELD``
again: handed back), it rejoins: the tree is the full one minus the vehicles still lost or
held, its obstacle goes.
The rows, the tree and the obstacles depend only on who is lost or held and on the held
vehicles' states, so every station that sees the same states flies the same loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.guidance.apf import OB_H, OB_R, OB_X, OB_Y
from gcs.guidance.formation import Survivors, reparent
from gcs.guidance.outer_loop import OuterLoop, obstacle_fields
from gcs.sim.scenario import ResolvedScenario

LEADER_POLICIES = ("continue", "hold", "land")  #: ``--on-leader-lost``


@dataclass(frozen=True)
class Loss:
    """One lost vehicle, as ``summary.json`` lists it."""

    sysid: int
    t_s: float  #: sim time of the tick the loss took effect [s]
    cause: str  #: e.g. "process exited (code -9)", "no telemetry for 1.0 s", "bus liveliness"

    def as_dict(self) -> dict:
        return {"sysid": self.sysid, "t_s": self.t_s, "cause": self.cause}


@dataclass
class Hold:
    """One time a vehicle was held by an operator, as ``summary.json`` lists it."""

    sysid: int
    from_s: float  #: sim time of the tick it left the formation [s]
    to_s: float | None = None  #: sim time of the tick it rejoined (None: held to the end)

    def as_dict(self) -> dict:
        return {"sysid": self.sysid, "from_s": round(self.from_s, 6),
                "to_s": None if self.to_s is None else round(self.to_s, 6)}


class Membership:
    """The lost and held vehicles of a run and the outer loop of the others.

    ``res``: the scenario (the held vehicles' obstacles); ``base``: the full formation's outer
    loop; ``sysids``: every vehicle's system id in scenario order (original index ``i`` is
    ``sysids[i]``).
    """

    def __init__(self, res: ResolvedScenario, base: OuterLoop, sysids: list[int],
                 policy: str = "continue") -> None:
        if policy not in LEADER_POLICIES:
            raise ValueError(f"leader policy is one of {LEADER_POLICIES}, got {policy!r}")
        self.res, self.base, self.sysids, self.policy = res, base, list(sysids), policy
        self.losses: list[Loss] = []
        self.holds: list[Hold] = []
        #: sysid -> (3,) where each vehicle held now was when its obstacle was put [m; ENU]
        self.held: dict[int, np.ndarray] = {}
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
        for loss in new:
            if self.held.pop(loss.sysid, None) is not None:
                self._end_hold(loss.sysid, loss.t_s)
        self._rebuild()
        return new

    def hold(self, sysid: int, t_s: float, position) -> bool:
        """Vehicle ``sysid`` is held by an operator at ``position`` (its state of tick
        ``t_s``): the first time, it leaves the formation and becomes an obstacle; later, its
        obstacle is moved if it is more than ``mission.held_moved_m`` from where it was put.
        Whether the outer loop changed. Raises ValueError when nobody is left to fly."""
        if sysid not in self._index or sysid in self.lost:
            return False
        position = np.array(position, dtype=np.float64)
        put = self.held.get(sysid)
        if put is not None and not (np.linalg.norm(position - put)
                                    > self.res.scenario.mission.held_moved_m):
            return False
        if put is None:
            if len(self.rows) == 1:
                raise ValueError("every other vehicle of the formation is lost or held")
            self.holds.append(Hold(sysid, t_s))
        self.held[sysid] = position
        self._rebuild()
        return True

    def release(self, sysid: int, t_s: float) -> bool:
        """Held vehicle ``sysid`` rejoins the formation at tick ``t_s`` (handed back by the
        operator); whether it was held."""
        if self.held.pop(sysid, None) is None:
            return False
        self._end_hold(sysid, t_s)
        self._rebuild()
        return True

    def _end_hold(self, sysid: int, t_s: float) -> None:
        next(h for h in reversed(self.holds) if h.sysid == sysid).to_s = t_s

    def _rebuild(self) -> None:
        """The survivors' tree (:func:`gcs.guidance.formation.reparent` of the lost and held
        vehicles) and outer loop, with an obstacle per held vehicle."""
        base = self.base
        out = frozenset(self._index[s] for s in self.lost | self.held.keys())
        if not out:
            self.survivors = Survivors(tuple(range(len(self.sysids))), base.guides,
                                       base.offsets, base.formation_distances)
            self._loop = base
            return
        self.survivors = reparent(base.guides, base.offsets, out)
        rows = list(self.survivors.rows)
        obstacles, keep_out = {}, base.keep_out
        if self.held:
            held = self.held_obstacles()
            obstacles = obstacle_fields(self.res, np.vstack([base.obstacles, held]))
            keep_out = held.copy()
            keep_out[:, OB_R] += self.res.scenario.apf.rho_uav_m
        self._loop = base._replace(
            guides=self.survivors.guides,
            offsets=np.ascontiguousarray(self.survivors.offsets),
            formation_distances=np.ascontiguousarray(self.survivors.distances),
            takeoff=np.ascontiguousarray(base.takeoff[rows]),
            keep_out=np.ascontiguousarray(keep_out),
            **obstacles,
        )

    def held_obstacles(self) -> np.ndarray:
        """(H, 4) the held vehicles' obstacles, in sysid order (the APF's row layout)."""
        mission = self.res.scenario.mission
        out = np.zeros((len(self.held), 4))
        for row, sysid in enumerate(sorted(self.held)):
            x, y, z = self.held[sysid].tolist()
            out[row, OB_X], out[row, OB_Y] = x, y
            out[row, OB_H] = max(z + mission.held_height_margin_m, 0.0)
            out[row, OB_R] = mission.held_radius_m
        return out

    def summary(self) -> dict:
        """``summary.json``'s ``lost_vehicles``, ``held_vehicles`` and the leader policy (when
        one applied)."""
        out: dict = {"lost_vehicles": [loss.as_dict() for loss in self.losses],
                     "held_vehicles": [hold.as_dict() for hold in self.holds]}
        if self.leader_lost:
            out["leader_lost_policy"] = self.policy
            out["leader_sysid"] = self.sysids[self.rows[0]]
        return out
