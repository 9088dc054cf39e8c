"""Receive-side fault injection: delay, jitter, drop, duplication and reordering, per link or for all.

The injector is a pure scheduler with the clock supplied by the caller, so one implementation serves both
clock modes::

    inj = FaultInjector(LinkFaults(delay=0.05, jitter=0.02, drop=0.1), seed=1)
    inj.push(msg, now, link="cf2")      # a message arrived (or was sent) at time `now`
    for msg in inj.pop_due(now): ...    # messages whose delivery time has come, in delivery order

* lockstep: ``now`` is sim time -- push with the message's own sim time (e.g. a plan's ``t0``), pop with
  the current tick's time. Results then do not depend on OS scheduling.
* realtime: ``now`` is ``time.monotonic()`` at arrival and at each poll.

Model, per message on a link with ``LinkFaults(delay=D, jitter=J, ...)``:

1. dropped with probability ``drop`` (nothing else happens to it);
2. delivery delay ``d = max(0, D + j)`` with ``j ~ U(-J, +J)`` (``jitter_dist="uniform"``, default) or
   ``j ~ N(0, J²)`` (``"normal"``); the clamp at 0 biases the mean up when J is comparable to D;
3. with probability ``reorder`` the message is held back a further ``reorder_delay`` (so later messages
   overtake it); jitter alone also reorders messages sent closer together than the jitter;
4. with probability ``duplicate`` a second copy is scheduled with its own independent delay.

Messages due at the same time come out in push order, and a link without faults is an exact
passthrough (same objects, same order, due at the push time, no random draws).

Randomness: one ``random.Random`` stream per link, seeded from ``(seed, link)``, so what happens on a link
depends only on that link's own message order (per-publisher order is kept by zenoh), not on how messages
of different links interleave.
"""

from __future__ import annotations

import argparse
import heapq
import itertools
import math
import random
import threading
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from typing import Generic, TypeVar

T = TypeVar("T")

ALL_LINKS = ""  # the link name used when the caller does not distinguish links
DEFAULT_REORDER_DELAY_S = 0.1


class JitterDist(StrEnum):
    UNIFORM = "uniform"  # j ~ U(-J, +J)
    NORMAL = "normal"  # j ~ N(0, J^2)


@dataclass(frozen=True)
class LinkFaults:
    """Faults of one link. Times in seconds of whatever clock the caller feeds the injector."""

    delay: float = 0.0
    jitter: float = 0.0
    jitter_dist: JitterDist = JitterDist.UNIFORM
    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_delay: float = DEFAULT_REORDER_DELAY_S

    def __post_init__(self) -> None:
        for name in ("delay", "jitter", "reorder_delay"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"fault {name} must be a finite number >= 0 s (got {v!r})")
            object.__setattr__(self, name, float(v))
        for name in ("drop", "duplicate", "reorder"):
            p = getattr(self, name)
            if not (isinstance(p, int | float) and 0.0 <= p <= 1.0):
                raise ValueError(f"fault {name} must be a probability in [0, 1] (got {p!r})")
            object.__setattr__(self, name, float(p))
        try:
            object.__setattr__(self, "jitter_dist", JitterDist(self.jitter_dist))
        except ValueError:
            raise ValueError(f"jitter_dist must be uniform or normal (got {self.jitter_dist!r})") from None

    @classmethod
    def from_ms(cls, latency_ms: float = 0.0, jitter_ms: float = 0.0, loss: float = 0.0,
                **kw: object) -> LinkFaults:
        """From the CLI's ``--latency-ms D --jitter-ms J --loss P``."""
        return cls(delay=latency_ms / 1000.0, jitter=jitter_ms / 1000.0, drop=loss, **kw)  # type: ignore[arg-type]

    @property
    def is_zero(self) -> bool:
        """True when the link passes messages through untouched."""
        return (self.delay == 0.0 and self.jitter == 0.0 and self.drop == 0.0 and self.duplicate == 0.0
                and self.reorder == 0.0)


NO_FAULTS = LinkFaults()

_SPEC_FIELDS = {
    "latency_ms": ("delay", 1e-3),
    "jitter_ms": ("jitter", 1e-3),
    "loss": ("drop", 1.0),
    "duplicate": ("duplicate", 1.0),
    "reorder": ("reorder", 1.0),
    "reorder_ms": ("reorder_delay", 1e-3),
}


def parse_link_spec(text: str, base: LinkFaults = NO_FAULTS) -> tuple[str, str, LinkFaults]:
    """``[RECEIVER>]SENDER:latency_ms=100,jitter_ms=20,loss=0.1,duplicate=0.05,reorder=0.05,reorder_ms=100``.

    Returns (receiver or "" for every receiver, sender link, faults). Fields left out keep ``base``'s values
    (the swarm-wide faults). Raises ValueError with one line on a bad spec."""
    head, sep, body = text.strip().partition(":")
    if not sep or not head:
        raise ValueError(f"--link-fault expects [RECEIVER>]SENDER:key=value,... (got {text!r})")
    receiver, _, sender = head.rpartition(">")
    values = asdict(base)
    for item in filter(None, (x.strip() for x in body.split(","))):
        key, eq, raw = item.partition("=")
        if not eq or key not in _SPEC_FIELDS:
            raise ValueError(f"--link-fault: unknown field {key!r} (have {', '.join(_SPEC_FIELDS)})")
        name, scale = _SPEC_FIELDS[key]
        try:
            values[name] = float(raw) * scale
        except ValueError:
            raise ValueError(f"--link-fault: {key} must be a number (got {raw!r})") from None
    return receiver, sender, LinkFaults(**values)


def add_fault_args(parser: argparse.ArgumentParser) -> argparse._ArgumentGroup:
    """The receive-side fault-injection flags every process that takes in plans shares (``swarmx agent``, and
    ``swarmx run``, which passes them on to its agents): ``--latency-ms --jitter-ms --loss --duplicate
    --reorder --link-fault --fault-seed``, read back by `LinkFaults.from_ms` and `parse_link_spec`."""
    g = parser.add_argument_group("fault injection on received plans (receive side)")
    g.add_argument("--latency-ms", type=float, default=0.0)
    g.add_argument("--jitter-ms", type=float, default=0.0)
    g.add_argument("--loss", type=float, default=0.0)
    g.add_argument("--duplicate", type=float, default=0.0, help="probability a plan is delivered twice")
    g.add_argument("--reorder", type=float, default=0.0, help="probability a plan is held back 100 ms")
    g.add_argument(
        "--link-fault",
        action="append",
        default=[],
        metavar="[RECEIVER>]SENDER:k=v,...",
        help="per-link faults (latency_ms, jitter_ms, loss, duplicate, reorder, reorder_ms); repeatable",
    )
    g.add_argument("--fault-seed", type=int, default=0)
    return g


@dataclass
class FaultStats:
    """Counters (copies handed out by ``FaultInjector.stats``)."""

    pushed: int = 0  # messages given to push()
    dropped: int = 0  # messages dropped
    delayed: int = 0  # scheduled copies (originals and duplicates) with a delay > 0
    duplicated: int = 0  # extra copies scheduled
    reordered: int = 0  # messages held back by the explicit reorder fault
    delivered: int = 0  # copies handed out by pop_due()

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@dataclass(order=True)
class _Entry(Generic[T]):
    due: float
    order: int
    msg: T = field(compare=False)


class FaultInjector(Generic[T]):
    """Thread-safe fault scheduler: ``push`` from a receive thread, ``pop_due`` from the owner's loop."""

    def __init__(self, default: LinkFaults = NO_FAULTS, per_link: Mapping[str, LinkFaults] | None = None,
                 seed: int = 0) -> None:
        self._default = default
        self._per_link: dict[str, LinkFaults] = dict(per_link or {})
        self._seed = int(seed)
        self._rngs: dict[str, random.Random] = {}
        self._heap: list[_Entry[T]] = []
        self._counter = itertools.count()
        self._lock = threading.Lock()
        self._stats = FaultStats()
        self._link_stats: dict[str, FaultStats] = {}

    # -- configuration
    def set_link(self, link: str, faults: LinkFaults | None) -> None:
        """Override one link's faults (``None`` restores the default)."""
        with self._lock:
            if faults is None:
                self._per_link.pop(link, None)
            else:
                self._per_link[link] = faults

    def set_default(self, faults: LinkFaults) -> None:
        with self._lock:
            self._default = faults

    def faults_for(self, link: str) -> LinkFaults:
        return self._per_link.get(link, self._default)

    @property
    def is_passthrough(self) -> bool:
        """True when no link has any fault configured."""
        return self._default.is_zero and all(f.is_zero for f in self._per_link.values())

    # -- scheduling
    def _rng(self, link: str) -> random.Random:
        rng = self._rngs.get(link)
        if rng is None:
            rng = self._rngs[link] = random.Random(f"swarmx-faults/{self._seed}/{link}")
        return rng

    @staticmethod
    def _draw_delay(f: LinkFaults, rng: random.Random) -> float:
        d = f.delay
        if f.jitter > 0.0:
            if f.jitter_dist is JitterDist.NORMAL:
                d += rng.gauss(0.0, f.jitter)
            else:
                d += rng.uniform(-f.jitter, f.jitter)
        return max(0.0, d)

    def push(self, msg: T, now: float, link: str = ALL_LINKS) -> None:
        """A message arrives on ``link`` at time ``now``; schedule it (or drop it)."""
        with self._lock:
            f = self._per_link.get(link, self._default)
            ls = self._link_stats.setdefault(link, FaultStats())
            self._stats.pushed += 1
            ls.pushed += 1
            if f.is_zero:
                heapq.heappush(self._heap, _Entry(now, next(self._counter), msg))
                return
            rng = self._rng(link)
            if f.drop > 0.0 and rng.random() < f.drop:
                self._stats.dropped += 1
                ls.dropped += 1
                return
            d = self._draw_delay(f, rng)
            if f.reorder > 0.0 and rng.random() < f.reorder:
                d += f.reorder_delay
                self._stats.reordered += 1
                ls.reordered += 1
            self._schedule(msg, now, d, ls)
            if f.duplicate > 0.0 and rng.random() < f.duplicate:
                self._stats.duplicated += 1
                ls.duplicated += 1
                self._schedule(msg, now, self._draw_delay(f, rng), ls)

    def _schedule(self, msg: T, now: float, d: float, ls: FaultStats) -> None:
        if d > 0.0:
            self._stats.delayed += 1
            ls.delayed += 1
        heapq.heappush(self._heap, _Entry(now + d, next(self._counter), msg))

    def pop_due(self, now: float) -> list[T]:
        """Every scheduled copy due at or before ``now``, earliest first (ties: push order)."""
        out: list[T] = []
        with self._lock:
            heap = self._heap
            while heap and heap[0].due <= now:
                out.append(heapq.heappop(heap).msg)
            self._stats.delivered += len(out)
        return out

    def next_due(self) -> float | None:
        """When the next scheduled copy is due (None when nothing is pending)."""
        with self._lock:
            return self._heap[0].due if self._heap else None

    def __len__(self) -> int:
        with self._lock:
            return len(self._heap)

    def clear(self) -> int:
        """Forget every pending copy; returns how many."""
        with self._lock:
            n = len(self._heap)
            self._heap.clear()
            return n

    # -- statistics
    def stats(self, link: str | None = None) -> FaultStats:
        """A copy of the counters, all links or one (``delivered`` is only counted for all links)."""
        with self._lock:
            s = self._stats if link is None else self._link_stats.get(link, FaultStats())
            return FaultStats(**asdict(s))
