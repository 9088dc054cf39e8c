"""The ``swarmx agent`` flags and the clock-mode enum, without heavy imports (``swarmx --help`` stays fast).

`agent.process` runs the process; this module only describes its command line.
"""

from __future__ import annotations

import argparse
from enum import StrEnum

from transport.config import add_zenoh_args
from transport.keys import DEFAULT_SWARM

DEFAULT_PLAN_WAIT_S = 5.0  # wall-clock bound on waiting for a tick's inputs
DEFAULT_GOAL_WAIT_S = 120.0  # wall-clock bound on waiting for the first goal


class ClockMode(StrEnum):
    """How agents are paced (ARCHITECTURE.md, "Two clock modes")."""

    LOCKSTEP = "lockstep"
    REALTIME = "realtime"


def add_agent_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The ``swarmx agent`` flags (zenoh connection flags included)."""
    parser.add_argument("--id", required=True, dest="drone_id", help="drone id ([A-Za-z0-9_-]+)")
    src = parser.add_argument_group("world and planner (one of)")
    src.add_argument("--scenario", default=None, help="scenario YAML file or built-in name")
    src.add_argument("--world-file", default=None, help="precomputed world (.npz from agent.worldfile)")
    src.add_argument("--planner-file", default=None, help="planner parameters as JSON (with --world-file)")
    parser.add_argument("--drones", type=int, default=None, help="scenario drone count override")
    parser.add_argument("--seed", type=int, default=None, help="scenario seed override")
    parser.add_argument("--swarm", default=DEFAULT_SWARM, help="swarm name (default %(default)s)")
    parser.add_argument("--mode", choices=[m.value for m in ClockMode], default=ClockMode.LOCKSTEP.value)
    parser.add_argument(
        "--plan-wait-s",
        type=float,
        default=DEFAULT_PLAN_WAIT_S,
        help="max wall seconds to wait for a tick's inputs (default %(default)s)",
    )
    parser.add_argument("--parent-pid", type=int, default=None, help="exit when this process dies")
    parser.add_argument("--nice", type=int, default=0, help="niceness increment for this process")
    faults = parser.add_argument_group("fault injection on received plans")
    faults.add_argument("--latency-ms", type=float, default=0.0)
    faults.add_argument("--jitter-ms", type=float, default=0.0)
    faults.add_argument("--loss", type=float, default=0.0)
    faults.add_argument("--fault-seed", type=int, default=0)
    parser.add_argument("--log-level", default="INFO")
    add_zenoh_args(parser)
    return parser
