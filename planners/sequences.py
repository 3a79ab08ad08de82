"""Contact sequences of the MINLP of 5.4: enumeration and order (thesis 5.4.5).

A contact sequence is the assignment of the binaries ``z`` written as an integer array
``(P, J)``: the region index of contact ``j`` during piece ``i``, or ``SWING``. The
sequences listed here satisfy every constraint of 5.4.5 on ``z`` alone (at most one region
(5.8), the ℓ1 switching rule (5.9), no two consecutive swing pieces, no flight, the
initial and final contacts) and the implied step-length and reachability cuts of the tight
formulation, and each contact's track has footholds on its own (an LP per track).
"""

from __future__ import annotations

import itertools

import numpy as np

from .footholds import footholds_feasible
from .regions import STEP_MARGIN, SWING, step_graph
from .scenario import Scenario


def _contact_tracks(n_p: int, k0, kf, n_e: int, step_ok, hops) -> list[tuple[int, ...]]:
    """All region/swing tracks of one contact over ``n_p`` pieces (5.4.5 on one contact)."""
    out = []

    def rec(track):
        i = len(track)
        if i == n_p:
            out.append(tuple(track))
            return
        prev = track[-1]
        opts = []
        if i == n_p - 1 and kf is not None:
            opts = [kf]
        else:
            opts = list(range(n_e)) + [SWING]
        for o in opts:
            if o == SWING:
                if prev == SWING:
                    continue  # no two consecutive swing pieces
            elif prev != SWING and prev != o:
                continue  # l1 rule: reassignment needs a swing piece
            elif prev == SWING:
                last = next((t for t in reversed(track) if t != SWING), None)
                if last is not None and not step_ok[last, o]:
                    continue  # step longer than delta_r_max
            if o != SWING and kf is not None and np.isfinite(hops[o, kf]):
                if (n_p - 1 - i) < 2 * hops[o, kf]:
                    continue  # cannot reach the final region any more
            elif o != SWING and kf is not None:
                continue
            rec(track + [o])

    rec([k0 if k0 is not None else SWING])
    return out


def candidate_sequences(
    scenario: Scenario,
    max_sequences: int | None = None,
    lp_filter: bool = True,
    seed: int | None = None,
) -> list[np.ndarray]:
    """Contact sequences ``(P, J)`` (region index or ``SWING``) that satisfy 5.4.5.

    Each contact's tracks obey (5.8), (5.9), no two consecutive swing pieces, the initial
    and final contacts, the step-length/reachability cuts, and have footholds on their own
    (an LP per track); pairs of tracks with a flight phase or with simultaneous regions
    further than ``2 max_com_to_contact_distance`` apart are dropped.

    Args:
        scenario: the planning problem.
        max_sequences: keep only the first ones of the order.
        lp_filter: also drop sequences whose footholds fail the joint LP (cross-over rule
            included, :func:`footholds_feasible`); the search does that lazily.
        seed: ``None`` breaks ties of the order lexicographically; an integer breaks them
            in a random order drawn from ``numpy.random.default_rng(seed)`` (the analogue of
            SCIP's permutation seed, to measure how much the time depends on the tie order).

    Returns:
        The sequences, ordered by fewest swing pieces, then fewest re-steps in the same
        region, then the latest swing piece, then the tie-break.
    """
    prm = scenario.parameters
    n_p, n_e = scenario.num_pieces, len(scenario.regions)
    dist, step_ok, hops = step_graph(scenario)
    tracks = []
    for j, ct in enumerate(scenario.contacts):
        tr = _contact_tracks(n_p, ct.region, scenario.final_regions[j], n_e, step_ok, hops)
        # footholds must exist for each contact on its own (one small LP per track)
        tracks.append([t for t in tr if footholds_feasible(scenario, np.array(t)[:, None], [j])])
    far = dist > 2 * prm["max_com_to_contact_distance"] + STEP_MARGIN
    seqs = []
    for combo in itertools.product(*tracks):
        s = np.array(combo).T  # (P, J)
        if not prm["allow_flight"] and np.any(np.all(s == SWING, axis=1)):
            continue
        ok = True
        for i in range(n_p):
            ks = [k for k in s[i] if k != SWING]
            if any(far[a, b] for a in ks for b in ks):
                ok = False
                break
        if ok and (not lp_filter or footholds_feasible(scenario, s)):
            seqs.append(s)

    def key(s):
        n_swing = int(np.sum(s == SWING))
        # a swing to the region the contact already stands in is a wasted step
        resteps = 0
        for j in range(s.shape[1]):
            col = [k for k in s[:, j]]
            for i in range(1, len(col) - 1):
                if col[i] == SWING and col[i - 1] == col[i + 1]:
                    resteps += 1
        swing_pieces = [i for i in range(n_p) if np.any(s[i] == SWING)]
        last_swing = max(swing_pieces) if swing_pieces else 0
        return (n_swing, resteps, last_swing)

    if seed is None:
        seqs.sort(key=lambda s: (key(s), tuple(s.ravel())))
    else:
        tie = np.random.default_rng(seed).permutation(len(seqs))
        order = sorted(range(len(seqs)), key=lambda n: (key(seqs[n]), tie[n]))
        seqs = [seqs[n] for n in order]
    return seqs[:max_sequences] if max_sequences else seqs


__all__ = ["SWING", "candidate_sequences"]
