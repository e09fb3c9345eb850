"""Colour and depth messages paired by timestamp, as they stream out of a bag.

Messages arrive in the bag's log order, each stream in its own time order; a colour frame is
paired with the nearest not yet used depth frame within ``tolerance`` seconds, decided as soon
as a depth frame later than that window has arrived (or the bag has ended), so only a few
frames wait at a time. Depth frames passed over and colour frames without a partner are
counted, not yielded: a dropped frame on one stream costs its partner, and drift between the
two clocks is absorbed while it stays within the tolerance.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any, Iterable, Iterator

#: Frames one stream may hold waiting for the other before the oldest is decided anyway (a
#: stream that stopped early must not make the other one pile up in memory).
MAX_WAITING = 8


@dataclass
class PairCounts:
    """Frames that found no partner, per stream."""

    unpaired_color: int = 0
    unpaired_depth: int = 0


@dataclass(frozen=True)
class Pair:
    """One colour frame and its depth partner: ``index`` is the colour frame's ordinal among all
    colour messages (a colour frame without a partner leaves a gap), ``t`` its stamp in seconds."""

    index: int
    t: float
    t_depth: float
    color: Any
    depth: Any


def pair_by_time(items: Iterable[tuple[bool, float, Any]], tolerance: float, counts: PairCounts,
                 first_index: int = 0) -> Iterator[Pair]:
    """Pairs from ``items`` = (is_colour, stamp seconds, payload) in arrival order.

    Colour frames are numbered from ``first_index`` in arrival order; ``counts`` is updated
    as frames are given up on."""
    cq: deque = deque()  # (index, t, payload)
    dq: deque = deque()  # (t, payload)
    n_color = first_index
    for is_color, t, payload in items:
        if is_color:
            cq.append((n_color, t, payload))
            n_color += 1
        else:
            dq.append((t, payload))
        yield from _decide(cq, dq, tolerance, counts, final=False)
    yield from _decide(cq, dq, tolerance, counts, final=True)
    counts.unpaired_depth += len(dq)
    dq.clear()


def _decide(cq: deque, dq: deque, tol: float, counts: PairCounts, final: bool) -> Iterator[Pair]:
    while cq:
        i, tc, cpay = cq[0]
        while dq and dq[0][0] < tc - tol:  # too old for this colour frame or any later one
            dq.popleft()
            counts.unpaired_depth += 1
        settled = final or len(cq) > MAX_WAITING or (dq and dq[-1][0] > tc + tol)
        if not settled:
            if len(dq) > MAX_WAITING:  # colour stopped: depth frames ahead of it are given up
                dq.popleft()
                counts.unpaired_depth += 1
                continue
            return
        best = None
        for k, (td, _) in enumerate(dq):
            if td > tc + tol:
                break
            if best is None or abs(td - tc) < abs(dq[best][0] - tc):
                best = k
        cq.popleft()
        if best is None:
            counts.unpaired_color += 1
            continue
        for _ in range(best):  # depth frames before the partner are left without one
            dq.popleft()
            counts.unpaired_depth += 1
        td, dpay = dq.popleft()
        yield Pair(i, tc, td, cpay, dpay)
    while not final and len(dq) > MAX_WAITING:  # no colour waiting: depth ahead of it is given up
        dq.popleft()
        counts.unpaired_depth += 1
