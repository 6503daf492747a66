"""Direct-collocation trajectory optimization for wheel-leg and track-leg robots
(paper Sec. II-F and III).

::

    from planners import tasks, solve
    tasks.names()
    result = solve(tasks.get("tracked_ellipse"), nodes=101)
    result.success, result.objective, result.iterations, result.solve_time
    result.t, result.q, result.v, result.u, result.lam, result.interpolate(1.3)

The NLP consumes the same symbolic expressions as the simulator
(``robot.dynamics(mode).expr``), see :mod:`planners.transcription`; where
the wheels roll on segments it writes them in fewer coordinates
(:mod:`planners.reduction`, ``solve(..., eliminate_contacts=...)``).
"""

from __future__ import annotations

from . import tasks
from .nlp import cache_info, clear_cache, initial_guess, solve
from .result import PlanningError, Result, Sample, Violation
from .tasks import Clearance, Constraint, NodeVars, Phase, Task
from .transcription import CONSTRAINT_LEVELS, ELIMINATIONS, TRANSCRIPTIONS, Transcription

__all__ = [
    "CONSTRAINT_LEVELS",
    "ELIMINATIONS",
    "TRANSCRIPTIONS",
    "Clearance",
    "Constraint",
    "NodeVars",
    "Phase",
    "PlanningError",
    "Result",
    "Sample",
    "Task",
    "Transcription",
    "Violation",
    "cache_info",
    "clear_cache",
    "initial_guess",
    "solve",
    "tasks",
]
