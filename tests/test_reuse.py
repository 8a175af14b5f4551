"""Incremental replanning (planner/reuse.py): a replan that reuses what planning the previous
trajectory computed gives the trajectory a plan from scratch gives on the same inputs.

The scratch side is a second Planner with ``reuse=False`` replanning the same trajectory (the
same start state and points, the same committed prefix), so the only difference is the reuse.
Durations and samples (pose, wheel speeds, torques at many times) must agree to 1e-9
relative; in practice they are the same doubles.  Random chains of 2-500 corners, both modes,
replans mid-line, mid-curve and with appended way-points, replans of replans, and on a map.
"""

from __future__ import annotations

import gc

import numpy as np
import pytest
from test_timing import ROBOT, check_limits

from twr.planner import Planner, PlanOptions, StartState, Trajectory, api
from twr.planner.errors import InfeasibleError, PlannerError
from twr.planner.occupancy import OccupancyGrid
from twr.planner.reuse import (
    MAX_DEPTH,
    MAX_RUNS,
    Block,
    Overlay,
    Repairs,
    Run,
    Spliced,
    overlay,
    shift_corner,
)
from twr.planner.waypoints import polyline_from_turns

REUSE = Planner(ROBOT)
SCRATCH = Planner(ROBOT, reuse=False)
REL = 1e-9


def random_chain(rng: np.random.Generator, n: int, sharp: bool = True) -> np.ndarray:
    """n corners of 5-178 degrees (pivots, stop-or-curve comparisons) or 10-150, lines
    0.15-1.8 m."""
    lo, hi = (5.0, 178.0) if sharp else (10.0, 150.0)
    turns = list(rng.uniform(lo, hi, n) * rng.choice([-1.0, 1.0], n))
    return polyline_from_turns(turns, list(rng.uniform(0.15, 1.8, n + 1)))


def same(a: Trajectory, b: Trajectory, n_t: int = 400) -> None:
    assert a.duration == pytest.approx(b.duration, rel=REL, abs=0.0)
    assert len(a.segments) == len(b.segments)
    assert [s.target for s in a.segments] == [s.target for s in b.segments]
    assert a.info["corners"] == b.info["corners"] or all(
        x["index"] == y["index"] and x["type"] == y["type"]
        for x, y in zip(a.info["corners"], b.info["corners"], strict=True))
    t = np.sort(np.random.default_rng(0).uniform(0.0, b.duration, n_t))
    sa, sb = a.sample(t), b.sample(t)
    for name in ("x", "y", "yaw", "v", "omega", "qd", "tau"):
        x, y = getattr(sa, name), getattr(sb, name)
        scale = max(1.0, float(np.max(np.abs(y))))
        assert np.max(np.abs(x - y)) <= REL * scale, name


def replan_time(rng: np.random.Generator, traj: Trajectory, where: str) -> float:
    """A time on a random line ("line"), curve ("curve") or anywhere, in the first 70 %."""
    kinds = traj.segment_kinds()
    want = {"line": "line", "curve": "bezier5"}.get(where)
    early = 0.7 * traj.duration  # (near the goal a replan may find no room to stop)
    idx = [k for k, kind in enumerate(kinds)
           if (want is None or kind == want) and traj.segments[k].t_start < early]
    seg = traj.segments[int(rng.choice(idx))] if idx else traj.segments[0]
    return seg.t_start + rng.uniform(0.05, 0.95) * seg.duration


def replan_both(rng: np.random.Generator, cur: Trajectory, options: PlanOptions,
                occupancy: OccupancyGrid | None = None) -> tuple[Trajectory, Trajectory]:
    """The same random replan with and without reuse; where one is refused (too close to a
    sharp corner at speed, say) the other must be refused with the same error, and another
    replan is drawn."""
    for _ in range(20):
        try:
            a = _replan(rng, cur, options, occupancy, REUSE)
        except PlannerError as exc:
            with pytest.raises(type(exc)) as info:
                _replan(rng, cur, options, occupancy, SCRATCH, again=True)
            assert str(info.value) == str(exc)
            continue
        return a, _replan(rng, cur, options, occupancy, SCRATCH, again=True)
    raise AssertionError("no feasible replan drawn")


_LAST: dict = {}


def _replan(rng: np.random.Generator, cur: Trajectory, options: PlanOptions,
            occupancy: OccupancyGrid | None, planner: Planner, again: bool = False
            ) -> Trajectory:
    if again:  # the same draw as the last call
        t, new, append = _LAST["args"]
        return planner.replan(cur, t, new, options, append=append, occupancy=occupancy)
    where = str(rng.choice(["line", "curve", "any"]))
    t = replan_time(rng, cur, where)
    route = np.asarray(cur.info["route"])
    if rng.uniform() < 0.4:  # way-points appended after the remaining ones
        new = route[-1] + rng.uniform(-1.0, 1.0, (int(rng.integers(1, 4)), 2))
        append = True
    else:  # the remaining way-points again (as a goal update re-sends them)
        k = cur.segments[cur.segment_index(t)].target
        new = route[max(k, 0) + 1:]
        append = False
    _LAST["args"] = (t, new, append)
    return planner.replan(cur, t, new, options, append=append, occupancy=occupancy)


@pytest.mark.parametrize("mode", ["paper", "optimal"])
@pytest.mark.parametrize("n, seed", [(2, 1), (7, 2), (30, 3), (120, 4), (500, 5)])
def test_replan_with_reuse_is_the_plan_from_scratch(mode: str, n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    options = PlanOptions(mode=mode)
    pts = random_chain(rng, n, sharp=n < 200)
    cur = REUSE.plan(StartState((0.0, 0.0), 0.0, 0.0), pts[1:], options)
    same(cur, SCRATCH.plan(StartState((0.0, 0.0), 0.0, 0.0), pts[1:], options))
    reused = 0
    for _ in range(4 if n < 200 else 2):
        a, b = replan_both(rng, cur, options)
        same(a, b)
        reused += REUSE.record_of(a).fold.taken is not None
        cur = a  # the next replan reuses this replan's record
    if n >= 30:
        assert reused > 0


@pytest.mark.parametrize("mode", ["paper", "optimal"])
def test_reuse_with_moving_starts_final_headings_and_v_final(mode: str) -> None:
    rng = np.random.default_rng(11)
    for _ in range(6):
        options = PlanOptions(mode=mode, v_final=float(rng.choice([0.0, 0.05])),
                              final_heading=float(rng.uniform(-3, 3)) if rng.uniform() < 0.5
                              else None)
        pts = random_chain(rng, int(rng.integers(3, 12)))
        start = StartState((0.0, 0.0), float(rng.uniform(-0.5, 0.5)), 0.1)
        cur = REUSE.plan(start, pts[1:], options)
        same(cur, SCRATCH.plan(start, pts[1:], options))
        for _ in range(3):
            a, b = replan_both(rng, cur, options)
            same(a, b)
            cur = a


@pytest.mark.parametrize("mode", ["paper", "optimal"])
def test_replans_that_hold_a_moving_robots_turn_point_are_exact(mode: str) -> None:
    """A detour ahead of the rest of a long route, sent while the robot is moving: the
    replan puts a turn point on its line; resent, the next replans hold it (planner.api
    _held_turn).  With and without reuse the same, and each the plan from scratch from the
    same state through the turn point and the same way-points."""
    rng = np.random.default_rng(51)
    options = PlanOptions(mode=mode)
    held = taken = 0
    for _ in range(4):
        pts = random_chain(rng, 20, sharp=False)
        cur = REUSE.plan(StartState((0.0, 0.0), 0.0, 0.0), pts[1:], options)
        t = replan_time(rng, cur, "line")
        pos, heading, _ = cur.state_at(t)
        k = cur.segments[cur.segment_index(t)].target
        aside = heading + float(rng.choice([-1.0, 1.0])) * rng.uniform(1.8, 2.8)
        detour = pos + rng.uniform(0.4, 1.0) * np.array([np.cos(aside), np.sin(aside)])
        new = np.vstack((detour, np.asarray(cur.info["route"])[max(k, 0) + 1:]))
        first = REUSE.replan(cur, t, new, options)
        same(first, SCRATCH.replan(cur, t, new, options))
        assert "turn_point" in first.info
        for dt in (0.05, 0.15):
            if first.segment_index(dt) != 0:
                break
            a = REUSE.replan(first, dt, new, options)
            same(a, SCRATCH.replan(first, dt, new, options))
            if a.info.get("turn_point") != first.info["turn_point"]:
                continue  # (the robot within its stopping distance of it: moved to that)
            held += 1
            taken += REUSE.record_of(a).fold.taken is not None
            pos, heading, speed = first.state_at(dt)
            start = StartState((float(pos[0]), float(pos[1])), heading, speed)
            same(a, SCRATCH.plan(start, np.vstack((first.info["turn_point"], new)), options))
    assert held >= 4 and taken >= 4  # (held, and the rest of the route reused)


def test_a_refused_hold_is_replanned_at_the_default_turn(monkeypatch: pytest.MonkeyPatch
                                                        ) -> None:
    """Where no plan fits the held turn point, the replan is made again without it: the
    replan it would be without a held point.  (No such goal was found in thousands of random
    ones: every one refused with the hold was refused without it too; the refusal is forced
    here.)"""
    rng = np.random.default_rng(51)
    options = PlanOptions()
    pts = random_chain(rng, 8, sharp=False)
    cur = SCRATCH.plan(StartState((0.0, 0.0), 0.0, 0.0), pts[1:], options)
    t = replan_time(rng, cur, "line")
    pos, heading, _ = cur.state_at(t)
    aside = heading + 2.3
    new = np.vstack((pos + 0.7 * np.array([np.cos(aside), np.sin(aside)]), pts[-3:]))
    first = SCRATCH.replan(cur, t, new, options)
    assert api._held_turn(first, 0.05) is not None  # (the next replan would hold it)
    held = SCRATCH.replan(first, 0.05, new, options)
    segments = Planner._segments
    holds = []

    def refuse_held(self, *args, hold=None, **kwargs):
        holds.append(hold)
        if hold is not None:
            raise InfeasibleError("forced: no corner at the held point", field="points")
        return segments(self, *args, **kwargs)

    monkeypatch.setattr(Planner, "_segments", refuse_held)
    got = SCRATCH.replan(first, 0.05, new, options)
    monkeypatch.setattr(api, "_held_turn", lambda *_: None)
    want = SCRATCH.replan(first, 0.05, new, options)
    assert [h is not None for h in holds] == [True, False, False]
    same(got, want)
    with pytest.raises(AssertionError):
        same(got, held)  # (the held point made another plan)


def open_map(pts: np.ndarray, unknown: bool) -> OccupancyGrid:
    """Free space around the chain (0.5 m margin), with an unknown block beside its middle
    (speed caps near it) when ``unknown``."""
    res = 0.05
    lo = pts.min(axis=0) - 0.8
    hi = pts.max(axis=0) + 0.8
    w, h = (np.ceil((hi - lo) / res)).astype(int)
    data = np.zeros((h, w), dtype=np.int8)
    if unknown:
        mid = pts[len(pts) // 2]
        i, j = ((mid - lo) / res).astype(int)
        data[max(j - 14, 0):max(j - 6, 1), max(i - 4, 0):i + 4] = -1
    return OccupancyGrid(res, (float(lo[0]), float(lo[1]), 0.0), data)


@pytest.mark.parametrize("mode", ["paper", "optimal"])
def test_reuse_on_a_map_is_exact(mode: str) -> None:
    rng = np.random.default_rng(21)
    options = PlanOptions(mode=mode)
    done = taken = limited = 0
    for trial in range(8):
        pts = random_chain(rng, 12, sharp=False)
        grid = open_map(pts, unknown=trial % 2 == 0)
        try:
            cur = REUSE.plan(StartState((0.0, 0.0), 0.0, 0.0), pts[1:], options,
                             occupancy=grid)
        except Exception:  # a chain that crosses itself near the unknown block
            continue
        same(cur, SCRATCH.plan(StartState((0.0, 0.0), 0.0, 0.0), pts[1:], options,
                               occupancy=grid))
        limited += cur.info["map"]["limited_segments"]
        for _ in range(2):
            a, b = replan_both(rng, cur, options, grid)
            same(a, b)
            taken += REUSE.record_of(a).fold.taken is not None
            cur = a
        done += 1
    assert done >= 4 and taken >= done and limited > 0  # reuse on the map, speed caps too


def test_replans_obey_the_limits() -> None:
    rng = np.random.default_rng(31)
    pts = random_chain(rng, 25)
    cur = REUSE.plan(StartState(), pts[1:], PlanOptions(mode="optimal"))
    for _ in range(3):
        cur, _ = replan_both(rng, cur, PlanOptions(mode="optimal"))
        check_limits(cur)


def test_no_reuse_across_options_and_the_record_goes_with_its_trajectory() -> None:
    rng = np.random.default_rng(41)
    pts = random_chain(rng, 20, sharp=False)
    cur = REUSE.plan(StartState(), pts[1:], PlanOptions(mode="optimal"))
    assert REUSE.record_of(cur) is not None and SCRATCH.record_of(cur) is None
    t = 0.3 * cur.duration
    k = cur.segments[cur.segment_index(t)].target
    other = PlanOptions(mode="optimal", r=0.05)
    a = REUSE.replan(cur, t, pts[1:][k:], other)
    assert REUSE.record_of(a).fold.taken is None  # other options: nothing taken over
    same(a, SCRATCH.replan(cur, t, pts[1:][k:], other))
    n = len(REUSE._records)
    del cur, a
    gc.collect()
    assert len(REUSE._records) < n


def test_spliced_sequences_shift_on_read_and_stay_bounded() -> None:
    items = [{"index": i, "type": "curve"} for i in range(10)]
    base = Spliced.of(items, shift_corner)
    runs = [Run(Block(items), 2, 5, 3), Run(Block(items), 0, 2, -1)]
    seq = Spliced(runs + base.part(8, 10, 1), shift_corner)
    assert [c["index"] for c in seq] == [5, 6, 7, -1, 0, 9, 10]
    assert seq[1:3] == ({"index": 6, "type": "curve"}, {"index": 7, "type": "curve"})
    assert [r.d for r in seq.part(2, 6, 1)] == [4, 0, 2]
    many = Spliced([Run(Block(items), i % 10, i % 10 + 1, 0) for i in range(3 * MAX_RUNS)],
                   shift_corner)
    assert len(many.runs) == 1 and len(many) == 3 * MAX_RUNS


def test_overlays_read_as_the_lists_they_stand_for() -> None:
    """Random replan-like compositions (a new head and tail around a shifted run of the
    previous sequence, patches), many generations deep: every value as in a list built by
    copying, and the depth bounded (copied into a list beyond MAX_DEPTH)."""
    rng = np.random.default_rng(3)
    seq: object = list(range(100))
    model = list(range(100))
    depths = []
    for gen in range(40):
        n_old = len(model)
        lo, hi = sorted(int(v) for v in rng.integers(0, min(n_old, 60) + 1, 2))
        delta = int(rng.integers(0, n_old - hi + 1))  # base[k + delta] for lo <= k < hi
        tail = [f"t{gen}.{i}" for i in range(int(rng.integers(5, 30)))]
        head = [f"h{gen}.{i}" for i in range(lo)]
        n = hi + len(tail)
        patches = ({int(k): f"p{gen}.{k}" for k in rng.integers(0, n, 3)}
                   if n and rng.uniform() < 0.5 else None)
        seq = overlay(n, head, lo, seq, hi, delta, tail, -hi, patches)
        model = head + model[lo + delta:hi + delta] + tail
        for k, v in (patches or {}).items():
            model[k] = v
        assert len(seq) == n
        assert [seq[k] for k in range(n)] == model
        assert list(seq) == model
        depths.append(seq.depth if isinstance(seq, Overlay) else 0)
        with pytest.raises(IndexError):
            seq[n]
    assert max(depths) == MAX_DEPTH and 0 in depths[MAX_DEPTH:]  # deep, then copied


def test_repairs_answer_as_the_set_they_stand_for() -> None:
    rng = np.random.default_rng(4)
    rep = Repairs([int(k) for k in rng.integers(0, 200, 30)])
    model = set(rep.own)
    for _ in range(3 * MAX_DEPTH):
        lo, hi = sorted(int(v) for v in rng.integers(0, 150, 2))
        delta = int(rng.integers(0, 50))
        own = {int(k) for k in rng.integers(0, 200, 4)} - set(range(lo, hi))
        rep = Repairs(own, rep, lo, hi, delta)
        model = own | {j - delta for j in model if lo + delta <= j < hi + delta}
        assert rep.depth <= MAX_DEPTH
        assert bool(rep) == bool(model)
        assert [k for k in range(-60, 260) if k in rep] == sorted(model)
        assert rep.within(-60, 260) == sorted(model)
        for a, b in rng.integers(-10, 210, (20, 2)).tolist():
            assert rep.any_in(a, b) == any(a <= k < b for k in model)


def test_long_chains_of_replans_are_the_plans_from_scratch() -> None:
    """Replans of replans past MAX_DEPTH generations (the shared per-segment values are
    copied there), in optimal mode with repairs taken over: each the plan from scratch."""
    rng = np.random.default_rng(21)
    options = PlanOptions(mode="optimal")
    pts = random_chain(rng, 60, sharp=False)
    cur = REUSE.plan(StartState((0.0, 0.0), 0.0, 0.0), pts[1:], options)
    deepest = 0
    for _ in range(MAX_DEPTH + 4):
        t = 0.02 * cur.duration * rng.uniform(0.5, 1.5)  # (a little further each time)
        k = cur.segments[cur.segment_index(t)].target
        route = np.asarray(cur.info["route"])[max(k, 0) + 1:]
        a = REUSE.replan(cur, t, route, options)
        same(a, SCRATCH.replan(cur, t, route, options))
        vb = REUSE.record_of(a).retime.rounds[0].vb
        deepest = max(deepest, vb.depth if isinstance(vb, Overlay) else 0)
        cur = a
    assert deepest >= MAX_DEPTH - 1


def _same_state(a: object, b: object) -> bool:
    """Two retiming states (planner.optimal: a curve's, a line's, None) with the same values."""
    if a is None or b is None or type(a) is not type(b):
        return a is b
    if hasattr(a, "cv"):  # a curve: its limits after the repairs so far
        return (a.version == b.version and np.array_equal(a.cap, b.cap)
                and np.array_equal(a.tables.tau, b.tables.tau))
    return a.length == b.length and a.top == b.top and a.rotation == b.rotation


def _same_value(a: object, b: object) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and np.array_equal(a, b)
    return a == b


def test_a_replans_retiming_rounds_are_those_of_a_plan_from_scratch() -> None:
    """Stronger than the same result: every round of a replan's retiming (states, limits,
    speeds, repairs), shared with the previous plan's where it took them over, has the
    values the same round from scratch has, so that the next replan takes over true ones."""
    rng = np.random.default_rng(8)
    options = PlanOptions(mode="optimal")
    fresh = Planner(ROBOT)  # (replans of REUSE's plans: from scratch, and keeps the trace)
    rounds_seen = 0
    for n in (40, 120):
        cur = REUSE.plan(StartState((0.0, 0.0), 0.0, 0.0), random_chain(rng, n)[1:], options)
        for _ in range(5):
            for _ in range(20):
                try:
                    a = _replan(rng, cur, options, None, REUSE)
                    break
                except PlannerError:
                    continue
            b = _replan(rng, cur, options, None, fresh, again=True)
            ra, rb = REUSE.record_of(a).retime, fresh.record_of(b).retime
            assert len(ra.rounds) == len(rb.rounds)
            for x, y in zip(ra.rounds, rb.rounds, strict=True):
                m = len(y.items)
                assert len(x.items) == m and len(x.vb) == len(x.vf) == m + 1
                assert all(_same_state(x.items[k], y.items[k]) for k in range(m))
                assert all(_same_value(x.brakes[k], y.brakes[k]) for k in range(m))
                assert [x.vb[k] for k in range(m + 1)] == [y.vb[k] for k in range(m + 1)]
                assert [x.vf[k] for k in range(m + 1)] == [y.vf[k] for k in range(m + 1)]
                assert x.repairs.within(0, m) == y.repairs.within(0, m)
            rounds_seen += len(ra.rounds) - 1
            cur = a
    assert rounds_seen > 0  # (repairs were taken over or made)


def test_a_plans_later_rounds_take_over_only_what_its_repairs_cannot_reach(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A plan from scratch computes, after its first round, only the segments a repair can
    reach (planner.optimal._backward_chain, _forward_chain: ``again``) and takes the rest
    over from the round before: every round the same, value for value, as the same round with
    every segment computed again."""
    from twr.planner import optimal

    rng = np.random.default_rng(11)
    options = PlanOptions(mode="optimal")
    backward, forward = optimal._backward_chain, optimal._forward_chain
    counts: list[tuple[int, int]] = []

    def counted(*args):
        out = backward(*args)
        if args[6] is not None:  # (a later round: how many segments it computed)
            counts.append((len(out[3]), len(args[0])))
        return out

    rounds_seen = 0
    for n in (60, 150):
        pts = random_chain(rng, n, sharp=False)[1:]
        monkeypatch.setattr(optimal, "_backward_chain", counted)
        taking = Planner(ROBOT)
        a = taking.plan(StartState((0.0, 0.0), 0.0, 0.0), pts, options)
        monkeypatch.setattr(optimal, "_backward_chain", lambda *args: backward(*args[:6]))
        monkeypatch.setattr(optimal, "_forward_chain", lambda *args: forward(*args[:12]))
        whole = Planner(ROBOT)
        b = whole.plan(StartState((0.0, 0.0), 0.0, 0.0), pts, options)
        monkeypatch.setattr(optimal, "_forward_chain", forward)
        same(a, b)
        assert a.duration == b.duration
        ra, rb = taking.record_of(a).retime, whole.record_of(b).retime
        assert len(ra.rounds) == len(rb.rounds)
        for x, y in zip(ra.rounds, rb.rounds, strict=True):
            m = len(y.items)
            assert all(_same_state(x.items[k], y.items[k]) for k in range(m))
            assert all(_same_value(x.brakes[k], y.brakes[k]) for k in range(m))
            assert list(x.vb) == list(y.vb) and list(x.vf) == list(y.vf)
            assert x.repairs.within(0, m) == y.repairs.within(0, m)
        rounds_seen += len(ra.rounds) - 1
    assert rounds_seen > 0
    assert counts and all(done < total // 4 for done, total in counts), counts


def test_a_later_round_computes_on_where_a_changed_curve_moves_the_limits() -> None:
    """Where a changed curve moves the braking limit at its start (here: its caps cut to a
    quarter), the segments below it are computed again until the limit meets the round
    before's, and the forward pass through them follows: the same values as every segment
    computed anew (no memo)."""
    from twr.planner import optimal

    pts = random_chain(np.random.default_rng(12), 40, sharp=False)[1:]
    planner = Planner(ROBOT)
    plan = planner.plan(StartState((0.0, 0.0), 0.0, 0.0), pts, PlanOptions(mode="optimal"))
    first = planner.record_of(plan).retime.rounds[0]
    segments = plan.segments
    tau = planner.retime_cache.torques(optimal.DEFAULT_SETTINGS)
    curves = [k for k, it in enumerate(first.items) if isinstance(it, optimal._CurveState)]
    moved = 0
    for k in curves[len(curves) // 2:]:
        cs = first.items[k]
        items = list(first.items)
        items[k] = optimal._CurveState(cs.cv, cs.cap * 0.25, cs.tables, cs.version + 1)
        v0, v1 = first.vf[0], first.vf[-1]
        brakes, vb, _, computed = optimal._backward_chain(
            items, v1, {}, again=(first.brakes, first.vb, (k,)))
        ref_b, ref_vb, _, _ = optimal._backward_chain(items, v1, {})
        assert all(_same_value(x, y) for x, y in zip(brakes, ref_b, strict=True))
        assert list(vb) == list(ref_vb)
        if vb[k] != first.vb[k]:
            moved += 1
            assert k - 1 in computed  # (the segment below it: computed, not taken over)
        outs, vf, _, _ = optimal._forward_chain(
            items, segments, brakes, vb, v0, v1, {}, tau,
            again=(first.outs, first.vf, computed[::-1]))
        ref_outs, ref_vf, _, _ = optimal._forward_chain(items, segments, ref_b, ref_vb, v0, v1,
                                                        {}, tau)
        assert list(vf) == list(ref_vf)
        assert [s.duration for s in outs] == [s.duration for s in ref_outs]
    assert moved > 0
