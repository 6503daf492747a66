"""The analytic simulator (no physics engine): the model's own constrained
equations of motion (paper eq. 1-3) integrated by compiled RK4 control steps,
with constraint projection and hybrid contact events.

```python
from trackleg_gym import robots, sim
robot = robots.load("wheel_ramp")
s = sim.Simulator(robot, dt=0.02)
state = s.initial_state(*robot.default_state())
state, info = s.step(state, [0.0])
traj = sim.rollout(robot, *robot.default_state(), controls=None, dt=0.02, duration=2.0)
```
"""

from __future__ import annotations

from .compiled import cache_dir
from .events import EVENT_KINDS, ContactEvent
from .rollout import Trajectory, rollout
from .simulator import (
    MAX_SUBSTEP,
    BatchStepInfo,
    SimState,
    Simulator,
    StepInfo,
    impact,
    project_state,
)

__all__ = [
    "EVENT_KINDS",
    "MAX_SUBSTEP",
    "BatchStepInfo",
    "ContactEvent",
    "SimState",
    "Simulator",
    "StepInfo",
    "Trajectory",
    "cache_dir",
    "impact",
    "project_state",
    "rollout",
]
