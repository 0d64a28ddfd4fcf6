"""The ``[dynamics]`` table of a case file: the defects moved in physical time (issue 21).

With ``[dynamics]`` the case's point defects (``[[defects]]`` and ``[[ensembles]]``) move with
the kinetic law ``v = M F`` from t = 0 to ``t_end``
(:func:`~fvk_dolfinx.analysis.dynamics.evolve_defects`; docs/derivations/dynamics.md)::

    [dynamics]    t_end, glide (1), climb (0: glide only), disclination (1), tol (1e-3),
                  capture_radius (0.05), exit_distance, stop_distance (capture_radius),
                  dt, dt_max, max_steps (500), field_times ([]), stability (false: the
                  unstable directions counted at every step, an unstable state switched
                  to the buckled branch)

The run writes ``NAME_trajectory.csv``, ``NAME_dynamics.json``, ``NAME_paths.png``, the
checkpoint and the fields at ``field_times`` into the output folder; the summary's
``dynamics`` entry has the reason it ended, the events and the survivors. ``python3 -m
fvk_dolfinx resume CASE.toml -o DIR`` goes on from the checkpoint (``NAME_dynamics_checkpoint.json``
and ``NAME_dynamics_state.npz``, rewritten at every accepted step) to ``t_end`` / ``max_steps``
of the case file as it is now (so a run stopped by a small ``max_steps`` or ``t_end`` can be
continued with larger ones); same ``--h``, any number of ranks.
"""

from __future__ import annotations

from typing import Any

from fvk_dolfinx.analysis.dynamics import Mobility, evolve_defects
from fvk_dolfinx.cases.schema import Checker, type_name

__all__ = ["DYNAMICS_KEYS", "check_dynamics", "dynamics_name", "run_dynamics"]

DYNAMICS_KEYS = ("t_end", "glide", "climb", "disclination", "tol", "capture_radius",
                 "exit_distance", "stop_distance", "dt", "dt_max", "max_steps", "field_times",
                 "stability")


def check_dynamics(ck: Checker, data: Any, continuation: bool) -> dict | None:
    """The ``[dynamics]`` settings with defaults, or None (problems go to ``ck``)."""
    if data is None:
        return None
    path = ("dynamics",)
    data = ck.table(data, path, DYNAMICS_KEYS)
    if continuation:
        ck.fail(path, "a case has either [dynamics] or [continuation], not both")
    pos = {"low": 0.0, "low_open": True}
    out = {
        "t_end": ck.number(data, path, "t_end", required=True, **pos,
                           rule="the final time"),
        "glide": ck.number(data, path, "glide", 1.0, low=0.0),
        "climb": ck.number(data, path, "climb", 0.0, low=0.0),
        "disclination": ck.number(data, path, "disclination", 1.0, low=0.0),
        "tol": ck.number(data, path, "tol", 1e-3, **pos),
        "capture_radius": ck.number(data, path, "capture_radius", 0.05, **pos),
        "exit_distance": ck.number(data, path, "exit_distance", None, low=0.0),
        "stop_distance": ck.number(data, path, "stop_distance", None, low=0.0),
        "dt": ck.number(data, path, "dt", None, **pos),
        "dt_max": ck.number(data, path, "dt_max", None, **pos),
        "max_steps": ck.number(data, path, "max_steps", 500, integer=True, low=1),
        "field_times": [],
        "stability": ck.boolean(data, path, "stability", False),
    }
    times = data.get("field_times", [])
    if not isinstance(times, list):
        ck.fail(path + ("field_times",), f"must be a list of times, got {type_name(times)}")
    else:
        for i, _ in enumerate(times):
            v = ck.number({"t": times[i]}, path + ("field_times", i), "t", low=0.0)
            if v is not None:
                out["field_times"].append(v)
    return out



def dynamics_name(case) -> str:
    """The stem of a case's [dynamics] files in its output folder."""
    return f"{case.name}_dynamics"


def run_dynamics(case, factory, defects, out_dir, log, resume: bool = False
                 ) -> tuple[Any, dict]:
    """The case's ``[dynamics]`` run: (last state, the summary's ``dynamics`` entry); with
    ``resume`` it goes on from the checkpoint in ``out_dir`` (``python3 -m fvk_dolfinx
    resume``), ``defects`` being the case's initial list."""
    s = case.dynamics
    traj = evolve_defects(
        factory, defects, s["t_end"],
        mobility=Mobility(s["glide"], s["climb"], s["disclination"]), tol=s["tol"],
        capture_radius=s["capture_radius"], exit_distance=s["exit_distance"],
        stop_distance=s["stop_distance"], dt=s["dt"],
        dt_max=s["dt_max"] if s["dt_max"] is not None else float("inf"),
        max_steps=s["max_steps"], field_times=s["field_times"], output=out_dir,
        name=dynamics_name(case), stability=s["stability"], log=log, resume=resume)
    summary = traj.summary()
    summary.pop("rows")
    summary["survivors"] = traj.rows[-1]["alive"] if traj.rows else 0
    stem = dynamics_name(case)
    summary["files"] = [f"{stem}_trajectory.csv", f"{stem}.json", f"{stem}_paths.png"]
    return traj.state, summary
