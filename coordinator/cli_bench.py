"""Command family: `swarmx bench ...` -- benchmarks.

`BENCHMARKS` maps a benchmark name to the function that registers its subparser; add `swarmx bench swarm`
(the paper's evaluation: sizes x trials x worlds) by adding an entry.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import TYPE_CHECKING

from coordinator.cli_common import EXIT_OK, add_common, fail

if TYPE_CHECKING:
    from agent.params import PlannerParams
    from coordinator.bench_solve import Problem


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    bench = sub.add_parser(
        "bench",
        help="benchmarks (solve: the AM solver alone)",
        description="Benchmarks. 'swarmx bench solve' times the AM solver on a fixed, seeded problem set.",
    )
    add_common(bench)
    bench.set_defaults(func=_no_benchmark)
    kinds = bench.add_subparsers(dest="benchmark", metavar="BENCHMARK", parser_class=type(bench))
    for register_benchmark in BENCHMARKS.values():
        register_benchmark(kinds)


def _no_benchmark(args: argparse.Namespace) -> int:
    fail(f"bench: choose a benchmark: {', '.join(BENCHMARKS)} (see 'swarmx bench --help')")


# ---------------------------------------------------------------------------- bench solve


def _register_solve(kinds: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = kinds.add_parser(
        "solve",
        help="time the AM solver alone over a fixed, seeded problem set",
        description="Time the AM solver alone over planning problems recorded from closed-loop rollouts "
        "(free space, 10 neighbours, obstacles). Prints a report; with --json the last line is one JSON "
        "object (p50_ms, p95_ms, max_ms, mean_iterations, converged_fraction, violations, ...).",
    )
    p.add_argument("--json", action="store_true", help="end with one line of JSON (machine-readable)")
    p.add_argument(
        "--quick",
        action="store_true",
        help="a reduced problem set (a few seconds; for tests, not for figures)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the problem set (default 0)")
    p.add_argument("--repeats", type=int, default=1, help="time each problem this many times, keep the best")
    add_common(p)
    p.set_defaults(func=cmd_bench_solve)


def quick_problem_set(params: PlannerParams, seed: int = 0) -> list[Problem]:
    """A small version of `bench_solve.problem_set`: one rollout per family, fewer ticks recorded."""
    import numpy as np

    from agent.world import AnalyticWorld, empty_world
    from coordinator import bench_solve as bs

    rng = np.random.default_rng(seed)
    problems: list[Problem] = []
    start = np.append(rng.uniform(-4, 4, 2), 1.0)
    goal = np.append(rng.uniform(-4, 4, 2), 1.0)
    problems += bs.rollout("free", empty_world(), start[None], goal[None], params, 20, range(0, 20, 4))
    n = 4
    ang = 2 * np.pi * np.arange(n) / n
    ring = np.stack([1.5 * np.cos(ang), 1.5 * np.sin(ang), np.full(n, 1.0)], axis=1)
    ring_world = AnalyticWorld(lo=(-4, -4, 0), hi=(4, 4, 3))
    problems += bs.rollout("neighbours", ring_world, ring, -ring * [1, 1, -1], params, 12, range(4, 12, 4))
    world = bs.obstacle_world(seed)
    a, b = (bs._free_point(world, rng, x) for x in (-3.5, 3.5))
    problems += bs.rollout("obstacles", world, a[None], b[None], params, 12, range(0, 12, 4))
    return problems


def cmd_bench_solve(args: argparse.Namespace) -> int:
    from agent.params import PlannerParams
    from coordinator import bench_solve as bs

    if args.repeats < 1:
        fail(f"bench solve: --repeats must be >= 1 (got {args.repeats})")
    params = PlannerParams()
    problems = quick_problem_set(params, args.seed) if args.quick else None
    result = bs.run(params, seed=args.seed, repeats=args.repeats, problems=problems)
    print(bs.format_report(result) + ("   [--quick: reduced problem set]" if args.quick else ""))
    if args.json:
        print(bs.main_json(result))
    sys.stdout.flush()
    return EXIT_OK


BENCHMARKS: dict[str, Callable[[argparse._SubParsersAction], None]] = {  # type: ignore[type-arg]
    "solve": _register_solve,
    # "swarm": coordinator.cli_bench_swarm.register   (the paper's evaluation; to be added)
}
