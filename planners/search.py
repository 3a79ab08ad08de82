"""Contact-sequence search: a primal heuristic for the MINLP of 5.4 (strategy ``"sequence"``).

1. Enumerate the contact sequences that satisfy every constraint of 5.4.5 on ``z`` alone
   and order them (:func:`~jaxloco.planners.sequences.candidate_sequences`); drop those
   without footholds under the linear foothold rules, lazily, one LP per sequence
   (:func:`~jaxloco.planners.footholds.footholds_feasible`).
2. For each sequence, solve the continuous part of the MINLP with ``z`` fixed, written
   without the big-M disjunctions, with Ipopt in three stages (:mod:`.nlp_stages`):
   without the torque balance (5.3) from a walking-like guess (a cheap kinematic filter);
   least squares on the torque-balance residual under all other constraints, stopped once
   the residual stalls (zero residual = feasible; a positive one rejects the sequence);
   the full NLP from that point. The NLP is built once per problem with the sequence as
   parameters and bounds (:class:`~jaxloco.planners.parametric_nlp.ParametricSequenceNLP`,
   the default), or once per sequence
   (:class:`~jaxloco.planners.sequence_nlp.SequenceNLP`).
3. Map the NLP point back to every variable of the MINLP (the inactive regions' local
   variables are projected into their boxes), check it with SCIP's own feasibility check
   on the original model (``checkSol``) and return it.

Every plan therefore satisfies the unmodified MINLP (SCIP's tolerances) and then passes
:func:`~jaxloco.planners.verifier.verify`; the decomposition only changes how a first
feasible point is searched for, not the problem. It is a heuristic: a sequence rejected
by a local NLP solve is not proven infeasible, so the search is not complete.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from .footholds import footholds_feasible
from .nlp_stages import (
    IPOPT_OPTIONS,
    KINEMATIC_MAX_ITER,
    KINEMATIC_OPTIONS,
    TORQUE_RESIDUAL_MAX,
)
from .parametric_nlp import ParametricSequenceNLP
from .problem import PlanningError, Problem
from .scip import check_in_scip
from .sequence_nlp import SequenceNLP
from .sequences import candidate_sequences

log = logging.getLogger("jaxloco.planners")

IPOPT_PER_SEQUENCE_S = 20.0  # CPU s of Ipopt per sequence before moving on


def solve_sequences(
    problem: Problem,
    time_limit: float | None = None,
    verbose: bool = False,
    parametric: bool = True,
    seed: int | None = None,
    kinematic_options: dict | None = None,
):
    """Try contact sequences in order until one gives a feasible point of the MINLP.

    Each sequence: the fixed-sequence NLP without the torque balance first (a fast
    kinematic filter), then the least-squares torque stage, then the full NLP
    (:meth:`~jaxloco.planners.nlp_stages.StagedSolve.solve_homotopy`); a point is
    accepted only if SCIP's check of the original MINLP passes.

    Args:
        problem: the built MINLP (:func:`jaxloco.planners.problem.build`).
        time_limit: CPU s for the whole search.
        verbose: show Ipopt's log.
        parametric: solve every sequence with one :class:`ParametricSequenceNLP` built
            for the problem (default); ``False`` builds a :class:`SequenceNLP` per sequence.
        seed: tie order of the candidates (:func:`candidate_sequences`).
        kinematic_options: Ipopt options of the kinematic stage (default
            ``KINEMATIC_OPTIONS``, Ipopt's infeasibility mode).

    Returns:
        ``(values, info)``: every MINLP variable's value, and ``rounds`` (one entry per
        sequence tried), ``time_s`` (CPU s, enumeration included), ``heuristic``.

    Raises:
        PlanningError: no sequence worked within the limit.
    """
    kin_opts = KINEMATIC_OPTIONS if kinematic_options is None else dict(kinematic_options)
    t_start = time.process_time()
    seqs = candidate_sequences(problem.scenario, lp_filter=False, seed=seed)
    rounds = []
    n_lp = 0
    par = None
    for seq in seqs:
        left = None if time_limit is None else time_limit - (time.process_time() - t_start)
        if left is not None and left <= 0.1:
            break
        if not footholds_feasible(problem.scenario, seq):
            n_lp += 1
            continue
        lim = IPOPT_PER_SEQUENCE_S if left is None else min(left, IPOPT_PER_SEQUENCE_S)
        # Kinematic filter first: the NLP without the torque balance.
        if parametric and par is None:
            par = ParametricSequenceNLP(problem)
        if par is not None and par.supports(seq):
            nlp = par.bind(seq)
        else:
            nlp = SequenceNLP(problem, seq, torque_balance=False)
        res = nlp.solve(
            nlp.initial_guess(), lim, verbose, max_iter=KINEMATIC_MAX_ITER, options=kin_opts
        )
        rnd = {
            "sequence": seq.tolist(),
            "stages": [f"{res['status']} ({res['iterations']} it)"],
            "ipopt_time_s": res["time_s"],
        }
        rounds.append(rnd)
        if res["max_violation"] > 1e-6:
            rnd["max_violation"] = res["max_violation"]
            log.info("sequence %s: %s", seq.T.tolist(), rnd["stages"])
            continue
        # Least-squares torque balance under the other constraints: zero residual means
        # the sequence is feasible; a clearly positive one rejects it (elastic stage).
        lsq = nlp.least_squares(res["x"], lim, verbose)
        rnd["stages"].append(f"{lsq['status']} ({lsq['iterations']} it)")
        rnd["ipopt_time_s"] += lsq["time_s"]
        rnd["torque_residual"] = lsq["objective"]
        # A stop on a small residual may leave an iterate slightly outside the other
        # constraints: the full NLP from it restores them (or the sequence fails there).
        if not lsq["objective"] <= TORQUE_RESIDUAL_MAX:
            rnd["max_violation"] = np.inf
            log.info("sequence %s: %s", seq.T.tolist(), rnd["stages"])
            continue
        nlp.add_torque_balance()
        res = nlp.solve_homotopy(lsq["x"], lim, verbose=verbose, kinematic_stage=False)
        rnd |= {
            "stages": rnd["stages"] + res["stages"],
            "ipopt_time_s": rnd["ipopt_time_s"] + res["time_s"],
            "max_violation": res["max_violation"],
        }
        log.info("sequence %s: %s", seq.T.tolist(), rnd["stages"])
        if res["max_violation"] <= 1e-7:
            values = nlp.minlp_values(res["x"])
            rnd["scip_check"] = check_in_scip(problem, values)
            if rnd["scip_check"]:
                info = {
                    "rounds": rounds,
                    "heuristic": "sequence+ipopt",
                    "n_candidates": len(seqs),
                    "n_rejected_by_lp": n_lp,
                    "ipopt_options": dict(IPOPT_OPTIONS) | {"kinematic_stage": dict(kin_opts)},
                    "nlp": nlp.kind,
                    "seed": seed,
                }
                return values, info | {"time_s": time.process_time() - t_start}
    raise PlanningError(
        f"sequence search: no feasible plan after {len(rounds)} NLPs "
        f"({n_lp} sequences rejected by the foothold LP) of {len(seqs)} sequences"
    )


__all__ = ["IPOPT_PER_SEQUENCE_S", "solve_sequences"]
