"""The vehicles' state in MAVLink's frames, computed once per tick for a whole batch.

The telemetry of every vehicle sends the same few conversions of its state many times a second
(ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, HIL_STATE_QUATERNION,
ATTITUDE_TARGET ...). :func:`state_frames` converts every row of a simulation's state at once,
through :mod:`link.frames` on arrays, the first time one of its vehicles asks at a tick, and
hands each vehicle its row as Python floats: a swarm's batch of N vehicles pays one conversion a
tick rather than one per message and vehicle, and a lone vehicle is a batch of one.
"""

from __future__ import annotations

import weakref
from typing import Any

import numpy as np

from link import frames

#: the conversions of each simulation, dropped with it
_BY_SIM: weakref.WeakKeyDictionary[Any, StateFrames] = weakref.WeakKeyDictionary()


class StateFrames:
    """Every vehicle's state of ``sim`` at its tick ``sim.k``, converted (:meth:`refresh`).

    Rows are vehicles (the batch's order). Per row: ``attitude`` is (roll, pitch, yaw [rad],
    p, q, r [rad/s]) of the FRD body in NED, body rates as MAVLink's ATTITUDE gives them;
    ``quaternion`` (w, x, y, z) of that attitude; ``ned`` (n, e, d [m], vn, ve, vd [m/s]);
    ``target_quaternion`` the controller's desired attitude (roll, pitch, yaw of its
    ``ctrl_out``) as a quaternion, or (1, 0, 0, 0) where one of them is not finite.
    ``position`` holds (n, e, d) [m] as float64 arrays of one value per vehicle (the batched
    telemetry converts them to geodetic coordinates for all vehicles at once).
    """

    def __init__(self, sim: Any) -> None:
        self.sim = sim
        self.k = -1
        self.attitude: list[tuple[float, ...]] = []
        self.quaternion: list[tuple[float, ...]] = []
        self.ned: list[tuple[float, ...]] = []
        self.target_quaternion: list[tuple[float, ...]] = []
        self.position: tuple[np.ndarray, ...] = ()

    def refresh(self) -> StateFrames:
        """Convert the state of tick ``sim.k`` if not done yet; returns self."""
        sim = self.sim
        if self.k == sim.k:
            return self
        x = sim.x
        roll, pitch, yaw = frames.att_paper_to_frd(x[:, 0], x[:, 2], x[:, 4])
        rd, pd, yd = frames.rates_paper_to_frd(x[:, 1], x[:, 3], x[:, 5])
        p, q, r = frames.euler_rates_to_body_rates(roll, pitch, rd, pd, yd)
        n, e, d = frames.pos_paper_to_ned(x[:, 6], x[:, 8], x[:, 10])
        vn, ve, vd = frames.vel_paper_to_ned(x[:, 7], x[:, 9], x[:, 11])
        c = sim.ctrl_out
        troll, tpitch, tyaw = frames.att_paper_to_frd(c[:, 0], c[:, 1], c[:, 2])
        finite = np.isfinite(troll) & np.isfinite(tpitch) & np.isfinite(tyaw)
        with np.errstate(invalid="ignore"):
            tq = np.array(frames.quaternion_frd(troll, tpitch, tyaw), ndmin=2)
        tq[:, ~finite] = np.array([[1.0], [0.0], [0.0], [0.0]])
        self.attitude = _rows(roll, pitch, yaw, p, q, r)
        self.quaternion = _rows(*frames.quaternion_frd(roll, pitch, yaw))
        self.ned = _rows(n, e, d, vn, ve, vd)
        self.position = tuple(np.asarray(v, dtype=float).reshape(-1) for v in (n, e, d))
        self.target_quaternion = _rows(*tq)
        self.k = sim.k
        return self


def _rows(*columns: Any) -> list[tuple[float, ...]]:
    """One tuple of Python floats per vehicle from per-vehicle columns."""
    return [tuple(row) for row in np.column_stack(columns).astype(float).tolist()]


def state_frames(sim: Any) -> tuple[StateFrames, int]:
    """(the conversions of the simulation ``sim`` flies in, its row there) for a vehicle's
    ``sim``: its batch's and its index for a member of a batch, its own and row 0 else;
    converted at the current tick."""
    owner, row = (sim.batch, sim.index) if getattr(sim, "member_of_batch", False) else (sim, 0)
    found = _BY_SIM.get(owner)
    if found is None:
        found = _BY_SIM[owner] = StateFrames(owner)
    return found.refresh(), row
