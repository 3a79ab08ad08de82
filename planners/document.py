"""Plan documents (``jaxloco.plan/1``): the schema, and assembling, writing and reading them.

A plan is plain JSON data. Besides the keys of the schema (``schema``, ``gravity``,
``mass``, ``regions``, ``initial``, ``pieces``, ``solver``) a jaxloco plan carries
``final`` (the required final contact situation and CoM velocity/acceleration) and
``limits`` (the problem parameters the plan was solved under) so that
:func:`~jaxloco.planners.verifier.verify` can re-check it without the scenario file or the
solver.

Control points are Bézier control points over each piece's phase ``s in [0, 1]``;
forces are per unit mass (``c'' = g + sum_j f_j``, thesis 5.2.4 with m = 1). Files are
strict JSON: non-finite numbers (e.g. a rejected sequence's violation in the solver's
report) are written as ``null``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxloco.files import write_json

PLAN_SCHEMA = "jaxloco.plan/1"


def make_plan(problem, solution: dict) -> dict:
    """Assemble a ``jaxloco.plan/1`` document from a solved problem (thesis 5.4).

    Args:
        problem: the built :class:`~jaxloco.planners.problem.Problem`.
        solution: its solution arrays
            (:func:`~jaxloco.planners.problem.solution_from_values`).

    Returns:
        The plan document (a dict of lists, strings and numbers).
    """
    sc = problem.scenario
    n_p = sc.num_pieces
    regions = [
        {
            "name": r.name,
            "vertices": r.vertices_world.tolist(),
            "normal": r.normal.tolist(),
            "mu": r.mu,
        }
        for r in sc.regions
    ]
    pieces = []
    for i in range(n_p):
        contacts = {}
        for j, ct in enumerate(sc.contacts):
            zk = np.flatnonzero(solution["z"][i, j])
            contacts[ct.name] = {
                "region": int(zk[0]) if len(zk) else None,
                "position": solution["r"][i, j].tolist(),
                "force": solution["f"][i, j].tolist(),
                "cop": solution["p"][i, j].tolist(),
            }
        pieces.append(
            {
                "duration": float(solution["dt"][i]),
                "com": solution["c"][i].tolist(),
                "contacts": contacts,
            }
        )
    prm = dict(sc.parameters)
    limits = {
        "timing": problem.timing,
        "min_dt": prm["min_dt"],
        "max_dt": prm["max_dt"],
        "max_cop_distance": prm["max_cop_distance"],
        "min_com_to_contact_distance": prm["min_com_to_contact_distance"],
        "max_com_to_contact_distance": prm["max_com_to_contact_distance"],
        "min_inter_contact_distance": prm["min_inter_contact_distance"],
        "max_force": prm["max_force"],
        "allow_flight": prm["allow_flight"],
        "crossover": None
        if sc.crossover is None
        else {
            "contacts": [sc.contacts[j].name for j in sc.crossover["contacts"]],
            "axis": sc.crossover["axis"],
            "min": sc.crossover["min"],
        },
    }
    return {
        "schema": PLAN_SCHEMA,
        "gravity": sc.gravity.tolist(),
        "mass": 1.0,
        "regions": regions,
        "initial": {
            "com": sc.com0.tolist(),
            "com_velocity": sc.comd0.tolist(),
            "contacts": {
                ct.name: {"region": ct.region, "position": ct.position.tolist()}
                for ct in sc.contacts
            },
        },
        "final": {
            "com_velocity": sc.final_com_velocity.tolist(),
            "com_acceleration": sc.final_com_acceleration.tolist(),
            "contacts": {ct.name: sc.final_regions[j] for j, ct in enumerate(sc.contacts)},
        },
        "limits": limits,
        "scenario": {"name": sc.name, "dx_mm": sc.dx_mm, "source": Path(sc.source).name},
        "pieces": pieces,
        "solver": solution["solver"],
    }


def save_plan(plan: dict, path: str | Path) -> Path:
    """Write ``plan`` as strict JSON (non-finite numbers as ``null``), atomically.

    The file gets the mode the user's umask gives (``0644`` under ``umask 022``); missing
    parent folders are created. Returns the path.
    """
    return write_json(path, plan, indent=1)


def load_plan(path: str | Path) -> dict:
    """Read a plan file (strict JSON; ``NaN``/``Infinity`` tokens are read too).

    Raises:
        ValueError: the file cannot be read, is not JSON or is not a JSON object.
    """
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: cannot read plan JSON: {e}") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: a plan must be a JSON object, got {type(doc).__name__}")
    return doc


__all__ = ["PLAN_SCHEMA", "load_plan", "make_plan", "save_plan"]
