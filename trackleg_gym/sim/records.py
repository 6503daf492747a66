"""The simulator's records: states, per-step information, event records.

:class:`SimState` is what :meth:`~trackleg_gym.sim.Simulator.step` takes and
returns; :class:`StepInfo` says what happened in one step and
:class:`BatchStepInfo` the same for a batch, as arrays.
:func:`new_event` builds a :class:`~trackleg_gym.sim.events.ContactEvent`
without the frozen dataclass's ``__init__`` (the event loop makes many).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from ..model.robot import Mode
from .events import ContactEvent

__all__ = ["BatchStepInfo", "SimState", "StepInfo", "new_event", "set_event_state"]


class SimState(NamedTuple):
    """A simulator state (immutable; ``state._replace(...)`` makes a copy).

    Attributes:
        t: time (s).
        q: coordinates (nq,), ordered as ``robot.coordinates``.
        v: their rates (nq,).
        mode: the contact mode (:class:`~trackleg_gym.model.Mode`).
    """

    t: float
    q: np.ndarray
    v: np.ndarray
    mode: Mode


class StepInfo(NamedTuple):
    """What happened during one control step (immutable).

    Attributes:
        contact_forces: ``{contact: (tangential, normal)}`` (N) for the
            contacts active at the end of the step, at the end state under the
            step's input, in the contact frame (tangent along the terrain
            feature, normal out of it; normal > 0 is compressive). A normal
            force < 0 means the contact was held although tensile, because
            releasing it would have let it sink back at once (no-slip contacts
            can be inconsistent that way, cf. Painleve's paradox); it is
            released at the next step where release is consistent.
        events: contact changes during the step, in time order.
        failure: None, or why the step stopped (the returned state is then
            the last good one).
        cone_ratio: with a friction coefficient, ``|tangential| / normal`` per
            active contact (inf if normal <= 0); else None.
        cone_violated: contacts whose ratio exceeds the friction coefficient.
    """

    contact_forces: dict[str, tuple[float, float]]
    events: list[ContactEvent] | tuple = ()
    failure: str | None = None
    cone_ratio: dict[str, float] | None = None
    cone_violated: tuple[str, ...] = ()


class BatchStepInfo(Sequence):
    """Per-state step information of :meth:`Simulator.step_batch`, as arrays
    (cheap) and, by indexing, as :class:`StepInfo` records.

    Attributes:
        contacts: contact names (``robot.contacts``).
        contact_forces: (N, n_contacts, 2) tangential and normal force (N), 0
            for contacts not in touch.
        in_contact: (N, n_contacts) bool.
        cone_ratio: (N, n_contacts) ``|tangential| / normal`` (NaN where not
            in touch), or None without friction coefficient.
        cone_violated: (N, n_contacts) bool, or None.
        events: per state, the list of :class:`ContactEvent` (mostly empty).
        failure: per state, None or the failure message.
    """

    def __init__(self, contacts, contact_forces, in_contact, cone_ratio, cone_violated, events, failure):
        self.contacts = list(contacts)
        self.contact_forces = contact_forces
        self.in_contact = in_contact
        self.cone_ratio = cone_ratio
        self.cone_violated = cone_violated
        self.events = events
        self.failure = failure

    def __len__(self) -> int:
        return len(self.failure)

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        cf = {c: (float(self.contact_forces[i, k, 0]), float(self.contact_forces[i, k, 1]))
              for k, c in enumerate(self.contacts) if self.in_contact[i, k]}
        ratio = None
        viol: tuple[str, ...] = ()
        if self.cone_ratio is not None:
            ratio = {c: float(self.cone_ratio[i, k]) for k, c in enumerate(self.contacts) if self.in_contact[i, k]}
            viol = tuple(c for k, c in enumerate(self.contacts) if self.cone_violated[i, k])
        return StepInfo(cf, list(self.events[i]), self.failure[i], ratio, viol)


def new_event(time: float, contact: str, feature: str, kind: str, previous: str | None) -> ContactEvent:
    """A :class:`ContactEvent` without state, built without the frozen
    dataclass's ``__init__`` (a few times cheaper; equal to
    ``ContactEvent(time, contact, feature, kind, previous)``)."""
    e = _object_new(ContactEvent)
    _object_setattr(e, "__dict__", {"time": time, "contact": contact, "feature": feature, "kind": kind,
                                    "previous": previous, "q": None, "v": None})
    return e


def set_event_state(evs: list, q: np.ndarray, v: np.ndarray) -> list:
    """Give the events just created by an event action (fresh objects, not
    shared) the state after the change (copies of q, v), in place."""
    for e in evs:
        d = e.__dict__
        d["q"], d["v"] = q.copy(), v.copy()
    return evs


_object_new = object.__new__
_object_setattr = object.__setattr__
