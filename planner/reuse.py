"""What a replan may reuse of the plan it replaces, and the sequences that share it.

A plan is a deterministic function of its inputs, and both of its stages are forward (or
backward) recurrences whose state is small.  A replan recomputes the recurrences from its
new start and, wherever its recomputed state equals the one the previous plan had at the
same place EXACTLY (bit for bit, with the same inputs from there on), splices in what the
previous plan computed from there: by construction the result is the one a plan from
scratch gives (docs/OPTIMAL.md, "Incremental replanning", has the argument).

* The fold (Algorithm 1, :func:`planner.algorithm1.fold`): corner k's segments and the next
  state depend only on the state of the open line (its start A and speed v_a), the corner's
  way-point p_k, the next one p_{k+1}, its end speed (v_final on the last corner, 0
  elsewhere), whether it is the first corner of a moving start, its own r and the options.
  :class:`FoldTrace` keeps the state before every corner; :meth:`FoldTrace.splice` finds the
  run of corners of the previous plan that a new corner can take over unchanged.
* The retiming (optimal mode, :func:`planner.optimal._retime`): rounds of a backward pass
  (from the goal), a forward pass (from the start) and repairs of the curves whose torque
  check failed.  A segment's backward limit depends on the limit at its end and on its own
  state (tables, caps, repaired limits); its forward profile on the speed at its start and its
  backward limit; its repair on its forward profile.  :class:`RoundTrace` keeps, per round,
  these per-segment values, so a replan splices the backward pass where its limit at a
  junction equals the previous one, and the forward pass where its speed does.

Shared sequences.  A replan's segments are mostly the previous plan's, with their way-point
indices shifted (the new route starts later).  :class:`Spliced` is a read-only sequence made of
runs of other sequences' items, each run with an index shift applied when an item is read (a
new item is made only then), so that a replan costs what it recomputes, not the length of the
path.  A sequence keeps at most :data:`MAX_RUNS` runs (then it is copied into one block), so the
memory a plan's record holds stays bounded by a few times the plan's own.  The retiming's
per-segment values (states, braking limits, junction speeds, repairs) are shared the same way:
an :class:`Overlay` reads a replan's own values before and after the range it took over and the
previous plan's inside it, a :class:`Repairs` the same for the set of repaired segments; both
are made in O(1) and copied into a plain list once they lie :data:`MAX_DEPTH` replans deep.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Generic, NamedTuple, TypeVar

import numpy as np

from .timed_segment import TimedSegment

T = TypeVar("T")
MAX_RUNS = 16  # runs per Spliced before it is copied into one block


def shift_segment(seg: TimedSegment, d: int) -> TimedSegment:
    """``seg`` heading to the way-point ``d`` places later in the route (-1 stays -1)."""
    if d == 0 or seg.target < 0:
        return seg
    return TimedSegment(seg.geometry, seg.profile, seg.t_start, seg.target + d, seg.corner_r,
                        seg.limit)


def shift_corner(info: dict[str, Any], d: int) -> dict[str, Any]:
    """A corner's diagnostics with its way-point index moved by ``d``."""
    return info if d == 0 else {**info, "index": info["index"] + d}


class Block:
    """Items made at once (a tuple), with the durations of segments when asked for."""

    __slots__ = ("items", "_durations")

    def __init__(self, items: Sequence[Any]) -> None:
        self.items = tuple(items)
        self._durations: np.ndarray | None = None

    def durations(self) -> np.ndarray:
        if self._durations is None:
            self._durations = np.array([s.profile.duration for s in self.items], dtype=float)
        return self._durations


class Run(NamedTuple):
    """Items ``lo:hi`` of ``block``, their indices shifted by ``d`` when read.  (A named
    tuple: a replan makes a few per pass, and a frozen dataclass costs three times as much to
    make.)"""

    block: Block
    lo: int
    hi: int
    d: int


class Spliced(Sequence[T], Generic[T]):
    """A read-only sequence of runs of blocks; ``shift(item, d)`` gives the item as this
    sequence has it (an item is made when it is first read, then kept)."""

    __slots__ = ("runs", "shift", "_ends", "_cache")

    def __init__(self, runs: list[Run], shift: Callable[[Any, int], Any]) -> None:
        if len(runs) > MAX_RUNS:  # copy into one block: reads and records stay cheap
            items = [shift(it, r.d) for r in runs for it in r.block.items[r.lo:r.hi]]
            runs = [Run(Block(items), 0, len(items), 0)]
        self.runs = runs
        self.shift = shift
        ends, n = [], 0
        for r in runs:
            n += r.hi - r.lo
            ends.append(n)
        self._ends = ends
        self._cache: dict[int, Any] | None = None

    @classmethod
    def of(cls, items: Sequence[Any], shift: Callable[[Any, int], Any]) -> Spliced:
        block = Block(items)
        return cls([Run(block, 0, len(block.items), 0)] if block.items else [], shift)

    def __len__(self) -> int:
        return self._ends[-1] if self._ends else 0

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return tuple(self[j] for j in range(*i.indices(len(self))))
        n = len(self)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError("Spliced index out of range")
        cache = self._cache
        if cache is None:
            cache = self._cache = {}  # (a dict: a replan reads a few of its n items)
        hit = cache.get(i)
        if hit is None:
            j = bisect.bisect_right(self._ends, i)
            run = self.runs[j]
            start = self._ends[j] - (run.hi - run.lo)
            hit = cache[i] = self.shift(run.block.items[run.lo + i - start], run.d)
        return hit

    def __iter__(self) -> Iterator[T]:
        for i in range(len(self)):
            yield self[i]

    def tolist(self) -> list[T]:
        """The items as a list (runs without a shift copied whole: a pass over every
        segment of a plan reads them from it, not one ``self[i]`` at a time)."""
        out: list[T] = []
        start = 0
        for run, end in zip(self.runs, self._ends, strict=True):
            if run.d == 0:  # (shift(item, 0) is the item itself)
                out.extend(run.block.items[run.lo:run.hi])
            else:
                out.extend(self[i] for i in range(start, end))
            start = end
        return out

    def part(self, lo: int, hi: int, d: int = 0) -> list[Run]:
        """The runs of items ``lo:hi``, their shifts increased by ``d``."""
        out = []
        start = 0
        for run, end in zip(self.runs, self._ends, strict=True):
            a, b = max(lo, start), min(hi, end)
            if a < b:
                off = run.lo - start
                out.append(Run(run.block, a + off, b + off, run.d + d))
            start = end
        return out

    def durations(self) -> np.ndarray:
        """Durations of the segments (a Spliced of TimedSegments), shifts do not change
        them."""
        parts = [r.block.durations()[r.lo:r.hi] for r in self.runs]
        return np.concatenate(parts) if parts else np.zeros(0)


class Runs(Generic[T]):
    """Builds a :class:`Spliced`: new items appended one by one, runs of other sequences
    added whole."""

    __slots__ = ("shift", "_runs", "_new", "n")

    def __init__(self, shift: Callable[[Any, int], Any]) -> None:
        self.shift = shift
        self._runs: list[Run] = []
        self._new: list[Any] = []
        self.n = 0

    def append(self, item: Any) -> None:
        self._new.append(item)
        self.n += 1

    def extend(self, items: Any) -> None:
        for it in items:
            self.append(it)

    def add(self, seq: Spliced, lo: int, hi: int, d: int) -> None:
        """Items ``lo:hi`` of ``seq``, their indices shifted by ``d``."""
        if hi <= lo:
            return
        self._flush()
        self._runs.extend(seq.part(lo, hi, d))
        self.n += hi - lo

    def _flush(self) -> None:
        if self._new:
            block = Block(self._new)
            self._runs.append(Run(block, 0, len(block.items), 0))
            self._new = []

    def build(self) -> Spliced:
        self._flush()
        return Spliced(self._runs, self.shift)


def same_float(a: float, b: float) -> bool:
    """a and b are the same double (0.0 and -0.0 differ; no NaN here)."""
    return a == b and (a != 0.0 or math.copysign(1.0, a) == math.copysign(1.0, b))


# ---------------------------------------------------------------------- the fold
@dataclass(frozen=True)
class Aligned:
    """New segments ``lo:hi`` are the previous plan's ``lo + delta : hi + delta``, their
    way-point indices shifted by ``d``."""

    lo: int
    hi: int
    delta: int
    d: int


@dataclass(frozen=True, eq=False)
class FoldTrace:
    """The fold of one plan: ``targets`` (n, 2), the state (x, y of A and v_a) before every
    corner k < n - 1 and before the final line (index n - 1), ``seg_at[k]`` the index of
    corner k's first segment in ``segments`` (n entries; ``seg_at[n-1]``: the final line's),
    one diagnostics dict per corner, and what else decides a corner: the start's motion
    (``moving``: its first corner is clipped, not refused), the per-corner r overrides and
    v_final."""

    targets: np.ndarray
    x: np.ndarray
    y: np.ndarray
    v: np.ndarray
    seg_at: np.ndarray
    segments: Spliced
    corners: Spliced
    moving: bool
    radii: tuple | None
    v_final: float
    taken: Aligned | None = None  # where this fold took over its predecessor's segments

    def r_of(self, k: int) -> float | None:
        return self.radii[k] if self.radii is not None and k < len(self.radii) else None

    def splice(self, targets: np.ndarray, k: int, a: Sequence[float], v_a: float, moving: bool,
               radii: Sequence[float | None] | None, v_final: float
               ) -> tuple[int, int] | None:
        """(j, c): the new fold's corners k .. k + c - 1 are this fold's corners j .. j + c - 1,
        unchanged: the state before corner k equals the one before corner j, and so do the
        way-points from there on (c + 1 of them), the end speeds, r and the start's motion
        where they apply.  None when no corner can be taken over."""
        n_old, n_new = len(self.targets), len(targets)
        p = targets[k]
        ax, ay = float(a[0]), float(a[1])
        # A replan's route ends as this one does, usually (the rest of it, or way-points
        # changed or inserted before its end): its corner k is this fold's corner
        # k + n_old - n_new.  Where that corner's way-point is p_k it is the one candidate,
        # found without a pass over the route (a route through the same point twice may
        # then miss a corner it could take over: that corner is computed, to the same
        # result); elsewhere (way-points appended, say) every old way-point at p_k is.
        guess = k + n_old - n_new
        if (0 <= guess < n_old - 1 and self.targets[guess, 0] == p[0]
                and self.targets[guess, 1] == p[1]):
            return self._splice_at(guess, targets, k, ax, ay, v_a, moving, radii, v_final)
        cand = np.flatnonzero((self.targets[:-1, 0] == p[0]) & (self.targets[:-1, 1] == p[1]))
        for j in cand.tolist():
            hit = self._splice_at(j, targets, k, ax, ay, v_a, moving, radii, v_final)
            if hit is not None:
                return hit
        return None

    def _splice_at(self, j: int, targets: np.ndarray, k: int, ax: float, ay: float,
                   v_a: float, moving: bool, radii: Sequence[float | None] | None,
                   v_final: float) -> tuple[int, int] | None:
        """:meth:`splice` with this fold's corner j as the candidate for the new corner k."""
        n_old, n_new = len(self.targets), len(targets)
        if not (same_float(float(self.x[j]), ax) and same_float(float(self.y[j]), ay)
                and same_float(float(self.v[j]), float(v_a))):
            return None
        m = min(n_old - j, n_new - k)
        old_pts, new_pts = self.targets[j:j + m], targets[k:k + m]
        if old_pts.tobytes() == new_pts.tobytes():  # (a replan's rest of the route: one
            run = m  # memcmp; the same doubles compare equal, and no NaN gets here)
        else:
            eq = np.all(old_pts == new_pts, axis=1)
            run = m if eq.all() else int(np.argmin(eq))  # way-points in common from p_k on
        c = run - 1  # corners need their next way-point too
        if c <= 0:
            return None
        # The end speed of the last corner taken over (v_final on a plan's last corner).
        last_old = j + c == n_old - 1
        last_new = k + c == n_new - 1
        if (v_final if last_new else 0.0) != (self.v_final if last_old else 0.0):
            c -= 1
        if c > 0 and (moving and k == 0) != (self.moving and j == 0):
            return None
        if radii is not None or self.radii is not None:  # (replans have none)
            while c > 0 and any(_r(radii, k + i) != self.r_of(j + i) for i in range(c)):
                c -= 1
        return (j, c) if c > 0 else None


def _r(radii: Sequence[float | None] | None, k: int) -> float | None:
    return radii[k] if radii is not None and k < len(radii) else None


# ---------------------------------------------------------------------- the retiming
MAX_DEPTH = 8  # overlays below an Overlay or Repairs before it is copied into a list


class Overlay(Sequence[T], Generic[T]):
    """n values of a replan's retiming round that share the previous plan's: value k is
    ``patches[k]`` where given (not None), else ``head[k]`` for k < lo, ``base[k + delta]`` for
    lo <= k < hi and ``tail[k + offset]`` from hi on.  Made in O(1), read in O(depth) (the
    overlays below it), so that a replan pays for the values it computes, not for n of them
    copied; :func:`overlay` copies into a list where the depth would pass
    :data:`MAX_DEPTH`."""

    __slots__ = ("n", "head", "lo", "base", "hi", "delta", "tail", "offset", "patches",
                 "depth", "_list")

    def __init__(self, n: int, head: Sequence[T] | None, lo: int, base: Sequence[T] | None,
                 hi: int, delta: int, tail: Sequence[T] | None, offset: int,
                 patches: dict[int, T] | None, depth: int) -> None:
        self.n, self.head, self.lo, self.base, self.hi = n, head, lo, base, hi
        self.delta, self.tail, self.offset, self.patches = delta, tail, offset, patches
        self.depth = depth
        self._list: list[T] | None = None

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, k):  # type: ignore[override]
        if not 0 <= k < self.n:  # (no slices, no negative indices: the passes need neither)
            raise IndexError("Overlay index out of range")
        p = self.patches
        if p is not None:
            hit = p.get(k)
            if hit is not None:
                return hit
        if k < self.lo:
            return self.head[k]  # type: ignore[index]
        if k < self.hi:
            return self.base[k + self.delta]  # type: ignore[index]
        return self.tail[k + self.offset]  # type: ignore[index]

    def __iter__(self) -> Iterator[T]:
        return iter(self.tolist())

    def tolist(self) -> list[T]:
        """The values as a list (kept: made once)."""
        if self._list is None:
            out = (_as_list(self.head)[:self.lo]
                   + _as_list(self.base)[self.lo + self.delta:self.hi + self.delta]
                   + _as_list(self.tail)[self.hi + self.offset:self.n + self.offset])
            for k, v in (self.patches or {}).items():
                out[k] = v
            self._list = out
        return self._list


def _as_list(seq: Sequence | None) -> list:
    if seq is None or type(seq) is list:
        return seq or []
    return seq.tolist()  # type: ignore[attr-defined]


def _depth(seq: object) -> int:
    return seq.depth if type(seq) in _NESTED else 0  # type: ignore[attr-defined]


def overlay(n: int, head: Sequence[T] | None, lo: int, base: Sequence[T] | None, hi: int,
            delta: int, tail: Sequence[T] | None, offset: int,
            patches: dict[int, T] | None = None) -> Sequence[T]:
    """An :class:`Overlay` of these parts, or a list of its values where it would lie more
    than :data:`MAX_DEPTH` overlays deep."""
    depth = 1 + max(_depth(head), _depth(base), _depth(tail))
    out = Overlay(n, head, lo, base, hi, delta, tail, offset, patches, depth)
    return out.tolist() if depth > MAX_DEPTH else out


class Repairs:
    """The segments whose state a retiming round's repairs changed: ``own`` (sorted), and
    where the round took over the previous plan's profiles on ``lo:hi``, the previous
    round's repairs ``base`` there (its index k + delta)."""

    __slots__ = ("own", "base", "lo", "hi", "delta", "depth", "_any")

    def __init__(self, own: Sequence[int], base: Repairs | None = None, lo: int = 0,
                 hi: int = 0, delta: int = 0) -> None:
        self.own = tuple(sorted(own))
        if base is not None and base.depth + 1 > MAX_DEPTH:
            # (copied: the taken-over ones as own repairs, nothing below)
            self.own = tuple(sorted((*self.own, *(j - delta for j in base.within(
                lo + delta, hi + delta)))))
            base = None
        self.base, self.lo, self.hi, self.delta = base, lo, hi, delta
        self.depth = 0 if base is None else base.depth + 1
        self._any = bool(self.own) or self.any_in(lo, hi)

    def __contains__(self, k: int) -> bool:
        own = self.own
        i = bisect.bisect_left(own, k)
        if i < len(own) and own[i] == k:
            return True
        return self.base is not None and self.lo <= k < self.hi and (k + self.delta) in self.base

    def __bool__(self) -> bool:
        return self._any

    def any_in(self, lo: int, hi: int) -> bool:
        """Whether one of them lies in lo:hi."""
        own = self.own
        if bisect.bisect_left(own, lo) < bisect.bisect_left(own, hi):
            return True
        a, b = max(lo, self.lo), min(hi, self.hi)
        return self.base is not None and a < b and self.base.any_in(a + self.delta,
                                                                    b + self.delta)

    def within(self, lo: int, hi: int) -> list[int]:
        """Those in lo:hi, sorted."""
        own = self.own
        out = list(own[bisect.bisect_left(own, lo):bisect.bisect_left(own, hi)])
        a, b = max(lo, self.lo), min(hi, self.hi)
        if self.base is not None and a < b:
            out += [j - self.delta for j in self.base.within(a + self.delta, b + self.delta)]
            out.sort()
        return out


_NESTED = (Overlay, Repairs)  # what has a depth (a type test: no subclasses, and faster)


@dataclass(frozen=True, eq=False)
class RoundTrace:
    """One round of the retiming (:func:`planner.optimal._retime`) over its n segments:
    ``items[k]`` the state segment k had in it, ``brakes[k]`` its backward limit, ``vb[k]``
    the backward limit speed at its start (``vb[n]`` = v_end), ``vf[k]`` the forward speed
    at its start (``vf[n]``: at the end), ``outs`` the profiles it gave, ``repairs`` the
    segments whose state the round's repairs changed (the next round's ``items`` differ
    there).  A plan from scratch keeps lists; a replan overlays (:class:`Overlay`) of its own
    values and the previous plan's."""

    items: Sequence
    brakes: Sequence
    vb: Sequence[float]
    vf: Sequence[float]
    outs: Spliced
    repairs: Repairs


@dataclass(frozen=True, eq=False)
class RetimeTrace:
    """Every round of one retiming; the last one is the result (it repaired nothing)."""

    rounds: list[RoundTrace]


# ---------------------------------------------------------------------- a plan's record
@dataclass(frozen=True, eq=False)
class PlanRecord:
    """What a replan of one trajectory may reuse: its fold, its retiming (optimal mode,
    None when it fell back or for other laws) and what both depended on (``key``: the
    options and the map)."""

    key: tuple
    fold: FoldTrace
    retime: RetimeTrace | None
