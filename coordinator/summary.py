"""Human-readable summary of a results dict (the ⚑ results file format), as a rich table."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from rich.console import Console
from rich.table import Table


def _num(x: Any, fmt: str = ".3f", unit: str = "") -> str:
    return "n/a" if x is None else f"{x:{fmt}}{unit}"


def failed_drones(results: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    """Per-drone entries of the drones that did not reach their (last) goal."""
    return {i: d for i, d in results["per_drone"].items() if not d["reached"]}


def summary_table(results: Mapping[str, Any]) -> Table:
    """Outcome, safety and solve-time figures of one run, plus one line per drone that failed."""
    col = results["collisions"]
    solve = results["solve_ms"]
    stats = results.get("planner_stats") or {}
    title = f"swarmx {results.get('mode', '')}: {results['scenario']} ({results['drones']} drones)"
    t = Table(title=title, show_header=False, title_justify="left")
    t.add_column("what", style="bold")
    t.add_column("value")
    ok = results["success"]
    t.add_row("success", "[green]yes[/green]" if ok else "[red]no[/red]")
    arrived = sum(bool(d["reached"]) for d in results["per_drone"].values())
    t.add_row("arrived", f"{arrived}/{results['drones']}")
    t.add_row("mission time", _num(results["mission_time_s"], ".2f", " s"))
    t.add_row(
        "sim time", f"{_num(results.get('sim_time_s'), '.2f', ' s')} ({results.get('ticks', '?')} ticks)"
    )
    t.add_row(
        "collisions",
        f"inter-agent {col['inter_agent']}, obstacle {col['obstacle']}, "
        f"out of bounds {col.get('out_of_bounds', 0)}",
    )
    t.add_row("min ellipsoid metric", _num(results["min_inter_agent_ellipsoid"]) + "  (>= 1 is safe)")
    t.add_row("min inter-agent distance", _num(results["min_inter_agent_distance_m"], ".3f", " m"))
    t.add_row("min obstacle distance", _num(results["min_obstacle_distance_m"], ".3f", " m"))
    t.add_row(
        "solve ms p50 / p95 / max",
        f"{_num(solve['p50'], '.1f')} / {_num(solve['p95'], '.1f')} / {_num(solve['max'], '.1f')}",
    )
    if stats:
        statuses = ", ".join(f"{k} {v}" for k, v in stats.get("statuses", {}).items() if v)
        t.add_row("planner", f"mean iterations {_num(stats.get('mean_iterations'), '.1f')}; {statuses}")
    if "wall_time_s" in results:
        t.add_row("wall time", _num(results["wall_time_s"], ".1f", " s"))
    lost = results.get("agents_lost_detail") or {}
    for i, d in failed_drones(results).items():
        far = d.get("final_goal_distance_m")
        detail = f"not at goal ({_num(far, '.2f', ' m')} away)" if far is not None else "not at goal"
        if d.get("removed_at_s") is not None:  # its agent died: say so first
            why = (lost.get(i) or {}).get("reason", "agent lost")
            detail = f"{why} at {_num(d['removed_at_s'], '.2f', ' s')}, {detail}"
        t.add_row(
            f"  {i}",
            f"[red]{detail}[/red]; infeasible plans {d['infeasible_plans']}/{d.get('plans', '?')}, "
            f"path {_num(d['path_length_m'], '.1f', ' m')}",
        )
    return t


def print_summary(results: Mapping[str, Any], console: Console | None = None) -> None:
    (console or Console()).print(summary_table(results))
