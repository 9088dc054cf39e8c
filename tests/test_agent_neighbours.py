"""Which plan an agent predicts a neighbour by when the sim gets no new plan of it (lost, or not accepted).

The sim flies such a drone along the last plan of it that it accepted, to the plan's end
(`sim.core.Simulator.remove`); the agent must pick that same plan, whatever newer ones it saw
(`agent.process._NeighbourInfo.flown_plan`). The whole path -- a killed agent in lockstep and realtime --
is covered with real processes in `test_runtime_realtime_faults`.
"""

from __future__ import annotations

import numpy as np

from agent.process import _NeighbourInfo
from transport.schema import PlanMsg


def plan(tick: int) -> PlanMsg:
    c = np.tile(np.array([float(tick), 0.0, 1.0]), (11, 1))
    return PlanMsg(sender="cf2", seq=tick, stamp=1.0e9, coeffs=c, t0=0.1 * tick, horizon=3.0, status="ok",
                   iterations=3, solve_ms=1.0, residuals={}, neighbours_used=1, tick=tick)


def test_flown_plan_is_the_newest_accepted_not_the_newest_seen() -> None:
    info = _NeighbourInfo()
    assert info.flown_plan() is None
    for k in range(4):
        info.plans[k] = plan(k)
    info.accepted_tick = 2  # its tick-3 plan came in, but the sim never took it (it died meanwhile)
    got = info.flown_plan()
    assert got is not None and got.tick == 2


def test_flown_plan_survives_pruning_and_takes_a_late_delivery() -> None:
    info = _NeighbourInfo()
    info.plans[5] = plan(5)
    info.accepted_tick = 7  # accepted up to 7, but 6 and 7 were not delivered yet (injected latency)
    assert info.flown_plan().tick == 5  # type: ignore[union-attr]
    info.prune(8)
    assert info.plans == {}
    assert info.flown_plan().tick == 5  # type: ignore[union-attr]  # kept though pruned
    info.plans[7] = plan(7)  # delivered late
    info.plans[9] = plan(9)  # newer than anything accepted: not flown
    assert info.flown_plan().tick == 7  # type: ignore[union-attr]
