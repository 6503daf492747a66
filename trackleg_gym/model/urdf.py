"""URDF files with the ``<trackleg>`` extension: reading and writing.

A robot file is ordinary URDF for what URDF already has (links with mass,
planar inertia and centre of mass; revolute/continuous joints with origin,
axis and limits; ``<transmission>`` for which joints a motor drives), plus one
``<trackleg version="1">`` element under ``<robot>`` for what URDF lacks:
wheels, (tracked) ellipses, rods, the base torque actuator, the default
terrain, the default contact mode, the default pose and the parameter table.
The full format, with an example, is documented in ``docs/urdf.md``.

The robots are planar by construction: the plane is x-y with y up, a link
frame's pose is (x, y, yaw), every joint axis is ``0 0 1`` (normal to the
plane) and every origin lies in the plane. Anything else is rejected with a
``ValueError`` that names the file, line and element and says what is
accepted.

The parser is the standard library's expat (no third-party URDF parser): see
``docs/urdf.md`` for why.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path
from typing import Any
from xml.parsers import expat

from ..terrain import polyline_problem
from .spec import TRACK_MODELS, EllipseShape, Joint, Link, RobotSpec, Rod, Wheel

__all__ = ["EXTENSION_VERSION", "load_urdf", "parse_urdf", "to_urdf_string", "write_urdf"]

EXTENSION_VERSION = "1"

_JOINT_TYPES = ("revolute", "continuous")
_TRACKLEG_CHILDREN = (
    "base_torque",
    "wheel",
    "ellipse",
    "rod",
    "terrain",
    "contact",
    "default_q",
    "parameter",
)
_PLAIN_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_INF_TEXT = {"inf": math.inf, "+inf": math.inf, "-inf": -math.inf}
MAX_MAGNITUDE = 1e9
"""Largest |number| a URDF attribute may hold (SI units): squares and fourth
powers of lengths and masses stay far from overflowing."""
MIN_POSITIVE = 1e-9
"""Smallest value of a quantity that must be > 0 (mass, inertia, radius, axis)."""
_TRUE = ("true", "1")
_FALSE = ("false", "0")


# ----------------------------------------------------------------------------- tree
class _El:
    """A parsed XML element that remembers its line and its parent."""

    __slots__ = ("attrib", "children", "line", "parent", "tag", "text")

    def __init__(self, tag: str, attrib: dict[str, str], line: int, parent: _El | None):
        self.tag, self.attrib, self.line, self.parent = tag, attrib, line, parent
        self.children: list[_El] = []
        self.text = ""

    def find_all(self, tag: str) -> list[_El]:
        return [c for c in self.children if c.tag == tag]

    def label(self) -> str:
        name = self.attrib.get("name")
        own = f'<{self.tag} name="{name}">' if name is not None else f"<{self.tag}>"
        chain = [own]
        p = self.parent
        while p is not None and p.tag != "robot":
            pn = p.attrib.get("name")
            chain.append(f'<{p.tag} name="{pn}">' if pn is not None else f"<{p.tag}>")
            p = p.parent
        return " in ".join(chain)


class _Source:
    """Where the text came from, for error messages."""

    def __init__(self, name: str):
        self.name = name

    def error(self, el: _El | None, msg: str) -> ValueError:
        where = (
            f"{self.name}: line {el.line}: {el.label()}: " if el is not None else f"{self.name}: "
        )
        return ValueError(where + msg)


def _parse_xml(text: str, src: _Source) -> _El:
    parser = expat.ParserCreate()
    stack: list[_El] = []
    roots: list[_El] = []

    def start(tag, attrs):
        parent = stack[-1] if stack else None
        el = _El(tag, dict(attrs), parser.CurrentLineNumber, parent)
        if parent is not None:
            parent.children.append(el)
        else:
            roots.append(el)
        stack.append(el)

    def end(tag):
        stack.pop()

    def chars(data):
        if stack:
            stack[-1].text += data

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CharacterDataHandler = chars
    try:
        parser.Parse(text, True)
    except expat.ExpatError as exc:
        raise ValueError(
            f"{src.name}: not well-formed XML: {expat.ErrorString(exc.code)} at line {exc.lineno}, "
            f"column {exc.offset + 1}; a URDF file must be one well-formed <robot> element"
        ) from None
    root = roots[0]
    if root.tag != "robot":
        raise src.error(root, "the root element must be <robot name=...>, the URDF robot element")
    return root


# ------------------------------------------------------------------------ attributes
def _attr(src: _Source, el: _El, name: str, what: str = "") -> str:
    if name not in el.attrib:
        raise src.error(el, f"missing required attribute {name!r}" + (f" ({what})" if what else ""))
    value = el.attrib[name].strip()
    if value == "":
        raise src.error(el, f"attribute {name!r} is empty" + (f"; need {what}" if what else ""))
    return value


def _float(src: _Source, el: _El, name: str, text: str, allow_inf: bool = False) -> float:
    """A plain decimal number (``-1.5``, ``2e-3``; ``inf``/``-inf`` where
    ``allow_inf``): no ``_`` digit separators, hex, ``nan`` or spaces inside,
    finite, with |value| <= MAX_MAGNITUDE."""
    t = text.strip()
    if allow_inf and t.lower() in _INF_TEXT:
        return _INF_TEXT[t.lower()]
    if not _PLAIN_NUMBER.fullmatch(t):
        what = "a finite number" if t.lower().lstrip("+-") in ("nan", "inf", "infinity") else "a number"
        raise src.error(el, f"attribute {name}={text!r} is not {what}; need a plain decimal number "
                            f"(digits with an optional sign, point and exponent, e.g. 0.25 or 2.5e-1)")
    v = float(t)
    if not abs(v) <= MAX_MAGNITUDE:
        raise src.error(el, f"attribute {name}={text!r} is out of range: need |{name}| <= {MAX_MAGNITUDE:g}")
    return v


def _num(
    src: _Source,
    el: _El,
    name: str,
    *,
    default: float | None = None,
    positive: bool = False,
    nonnegative: bool = False,
    allow_inf: bool = False,
    unit: str = "",
) -> float:
    """A numeric attribute; required unless ``default`` is given."""
    if name not in el.attrib and default is not None:
        return default
    need = "a number > 0" if positive else "a number >= 0" if nonnegative else "a number"
    if unit:
        need += f" ({unit})"
    v = _float(src, el, name, _attr(src, el, name, need), allow_inf)
    if positive and not v >= MIN_POSITIVE:
        raise src.error(el, f"{name}={v!r} is not accepted; need {need}" + (
            f" (at least {MIN_POSITIVE:g})" if v > 0 else ""))
    if nonnegative and not v >= 0:
        raise src.error(el, f"{name}={v!r} is not accepted; need {need}")
    return v


def _vec(src: _Source, el: _El, name: str, n: int, default: tuple[float, ...] | None = None):
    if name not in el.attrib and default is not None:
        return default
    text = _attr(src, el, name, f"{n} numbers separated by spaces")
    parts = text.replace(",", " ").split()
    if len(parts) != n:
        raise src.error(el, f"attribute {name}={text!r} has {len(parts)} numbers; need {n}")
    return tuple(_float(src, el, name, p) for p in parts)


def _bool(src: _Source, el: _El, name: str, default: bool) -> bool:
    if name not in el.attrib:
        return default
    text = el.attrib[name].strip().lower()
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    raise src.error(el, f"attribute {name}={el.attrib[name]!r} is not accepted; use true or false")


def _one(src: _Source, el: _El, tag: str, required: bool, what: str) -> _El | None:
    found = el.find_all(tag)
    if len(found) > 1:
        raise src.error(found[1], f"<{tag}> appears {len(found)} times; at most one is accepted")
    if not found:
        if required:
            raise src.error(el, f"missing <{tag}> element; need {what}")
        return None
    return found[0]


def _planar_origin(src: _Source, el: _El, what: str) -> tuple[float, float, float]:
    """(x, y, yaw) of an ``<origin xyz rpy>`` child; z, roll and pitch must be 0."""
    org = _one(src, el, "origin", False, "")
    if org is None:
        return 0.0, 0.0, 0.0
    x, y, z = _vec(src, org, "xyz", 3, (0.0, 0.0, 0.0))
    roll, pitch, yaw = _vec(src, org, "rpy", 3, (0.0, 0.0, 0.0))
    if z != 0.0:
        raise src.error(
            org, f"xyz z={z!r} is not accepted: {what} lies in the x-y plane, need z = 0"
        )
    if roll != 0.0 or pitch != 0.0:
        raise src.error(
            org,
            f"rpy roll={roll!r}, pitch={pitch!r} is not accepted: the robot is planar, "
            f'only a yaw about z is allowed (rpy="0 0 yaw")',
        )
    return x, y, yaw


# ---------------------------------------------------------------------------- parsing
def _read_text(text_or_path: str | os.PathLike) -> tuple[str, str]:
    if isinstance(text_or_path, os.PathLike):
        p = Path(text_or_path)
        return p.read_text(encoding="utf-8"), str(p)
    if not isinstance(text_or_path, str):
        raise TypeError(f"parse_urdf needs URDF text or a path, got {type(text_or_path).__name__}")
    if text_or_path.lstrip().startswith("<"):
        return text_or_path, "<urdf text>"
    p = Path(text_or_path)
    return p.read_text(encoding="utf-8"), str(p)


def _parse_link(src: _Source, el: _El) -> Link:
    name = _attr(src, el, "name", "a unique link name")
    inertial = _one(
        src, el, "inertial", True, "<inertial> with <mass value> > 0 and <inertia izz> > 0"
    )
    cx, cy, _ = _planar_origin(src, inertial, "the centre of mass")
    mass_el = _one(src, inertial, "mass", True, "<mass value=...> > 0 kg")
    mass = _num(src, mass_el, "value", positive=True, unit="kg")
    inertia_el = _one(src, inertial, "inertia", True, "<inertia izz=...> > 0 kg m^2")
    izz = _num(src, inertia_el, "izz", positive=True, unit="kg m^2, about the centre of mass")
    for k in ("ixx", "ixy", "ixz", "iyy", "iyz"):  # out-of-plane: checked, then unused
        if k in inertia_el.attrib:
            _num(src, inertia_el, k)
    return Link(name, mass, izz, (cx, cy))


def _parse_joint(src: _Source, el: _El, links: dict[str, _El]) -> Joint:
    name = _attr(src, el, "name", "a unique joint name")
    jtype = _attr(src, el, "type", f"one of {_JOINT_TYPES}")
    if jtype not in _JOINT_TYPES:
        hint = (
            " (the base is floating by construction: do not add a joint to a world link)"
            if jtype in ("floating", "planar")
            else ""
        )
        raise src.error(el, f"type={jtype!r} is not accepted; accepted: {_JOINT_TYPES}{hint}")
    ends = {}
    for role in ("parent", "child"):
        r = _one(src, el, role, True, f"<{role} link=...>")
        ln = _attr(src, r, "link", "a link name")
        if ln not in links:
            raise src.error(
                r, f"{role} link {ln!r} is not a <link> of this robot; known links: {list(links)}"
            )
        ends[role] = ln
    if ends["parent"] == ends["child"]:
        raise src.error(
            el, f"parent and child are both {ends['parent']!r}; a joint connects two links"
        )
    x, y, yaw = _planar_origin(src, el, "the joint")
    axis = _one(src, el, "axis", True, '<axis xyz="0 0 1"/> (URDF\'s default 1 0 0 is not planar)')
    ax = _vec(src, axis, "xyz", 3)
    norm = math.sqrt(sum(c * c for c in ax))
    if norm == 0 or abs(ax[0]) > 1e-12 * norm or abs(ax[1]) > 1e-12 * norm:
        raise src.error(
            axis,
            f'xyz="{axis.attrib["xyz"]}" is not accepted: a planar joint turns about the plane '
            'normal, need xyz="0 0 1"',
        )
    if ax[2] < 0:
        raise src.error(
            axis,
            f'xyz="{axis.attrib["xyz"]}" (clockwise) is not accepted: need xyz="0 0 1"; flip '
            "the joint by negating its coordinate (swap and negate lower/upper)",
        )
    for tag in ("mimic",):
        if el.find_all(tag):
            raise src.error(
                el.find_all(tag)[0], "<mimic> is not supported: every joint is independent"
            )
    dyn = _one(src, el, "dynamics", False, "")
    if dyn is not None:
        for k in ("damping", "friction"):
            if _num(src, dyn, k, default=0.0) != 0.0:
                raise src.error(dyn, f"{k} is not modelled; accepted: 0 or no <dynamics>")
    limit = _one(
        src,
        el,
        "limit",
        jtype == "revolute",
        "<limit effort=... lower=... upper=...> for a revolute joint",
    )
    effort, lower, upper = 0.0, None, None
    if limit is not None:
        effort = _num(
            src,
            limit,
            "effort",
            default=None if jtype == "revolute" else 0.0,
            nonnegative=True,
            unit="N m",
        )
        if jtype == "revolute":
            lo = _num(src, limit, "lower", allow_inf=True, unit="rad; -inf = unlimited")
            hi = _num(src, limit, "upper", allow_inf=True, unit="rad; inf = unlimited")
            if lo == math.inf or hi == -math.inf or lo > hi:
                raise src.error(
                    limit, f"lower={lo!r}, upper={hi!r} is not accepted; need lower <= upper"
                )
            lower = None if lo == -math.inf else lo
            upper = None if hi == math.inf else hi
    return Joint(name, ends["parent"], ends["child"], (x, y), yaw, False, effort, lower, upper)


def _check_tree(
    src: _Source, link_els: dict[str, _El], joints: list[Joint], joint_els: list[_El]
) -> str:
    """Check the joints form one tree; return its root (the floating base)."""
    parent_of: dict[str, tuple[str, _El]] = {}
    for j, el in zip(joints, joint_els):
        if j.child in parent_of:
            other = parent_of[j.child][0]
            raise src.error(
                el,
                f"link {j.child!r} already has a parent through joint {other!r}; a link has "
                "at most one parent joint (a planar tree, no closed loop)",
            )
        parent_of[j.child] = (j.name, el)
    roots = [ln for ln in link_els if ln not in parent_of]
    if not roots:
        raise src.error(
            joint_els[0],
            "the joints form a cycle (every link has a parent); a robot is a tree whose "
            "root link (the floating base) is no joint's child",
        )
    if len(roots) > 1:
        raise src.error(
            link_els[roots[1]],
            f"links {roots} have no parent joint; a robot is one tree with a single "
            "root link (the floating base): connect the others with joints",
        )
    reach, frontier = {roots[0]}, [roots[0]]
    while frontier:
        p = frontier.pop()
        for j in joints:
            if j.parent == p and j.child not in reach:
                reach.add(j.child)
                frontier.append(j.child)
    lost = [ln for ln in link_els if ln not in reach]
    if lost:
        el = next(e for j, e in zip(joints, joint_els) if j.child in lost)
        raise src.error(
            el,
            f"links {lost} form a cycle not connected to the base {roots[0]!r}; a robot is a tree",
        )
    return roots[0]


def _parse_transmissions(src: _Source, root: _El, joints: list[Joint]) -> list[Joint]:
    by_name = {j.name: i for i, j in enumerate(joints)}
    actuated: dict[str, _El] = {}
    for tr in root.find_all("transmission"):
        _attr(src, tr, "name", "a transmission name")
        types = [t.text.strip() for t in tr.find_all("type")] + (
            [tr.attrib["type"].strip()] if "type" in tr.attrib else []
        )
        for t in types:
            if not t.endswith("SimpleTransmission"):
                raise src.error(
                    tr,
                    f"type {t!r} is not accepted; accepted: "
                    "transmission_interface/SimpleTransmission (a direct drive)",
                )
        jels = tr.find_all("joint")
        if len(jels) != 1:
            raise src.error(
                tr, f"has {len(jels)} <joint> elements; a SimpleTransmission drives exactly one"
            )
        jn = _attr(src, jels[0], "name", "the driven joint's name")
        if jn not in by_name:
            raise src.error(
                jels[0], f"joint {jn!r} is not a <joint> of this robot; known: {list(by_name)}"
            )
        if jn in actuated:
            raise src.error(
                tr,
                f"joint {jn!r} is already driven by the transmission on line "
                f"{actuated[jn].line}; one actuator per joint",
            )
        for act in tr.find_all("actuator"):
            for mr in act.find_all("mechanicalReduction"):
                red = _float(src, mr, "mechanicalReduction", mr.text or "")
                if red != 1.0:
                    raise src.error(
                        mr,
                        f"{red!r} is not accepted; need 1 (the joint's <limit effort> "
                        "is the torque bound at the joint)",
                    )
        j = joints[by_name[jn]]
        if not j.effort_limit > 0:
            raise src.error(
                tr,
                f"drives joint {jn!r} whose <limit effort> is {j.effort_limit!r}; an "
                "actuated joint needs effort > 0 (N m)",
            )
        actuated[jn] = tr
        joints[by_name[jn]] = dataclasses.replace(j, actuated=True)
    return joints


def _parse(text: str, src: _Source):
    """Parse into (spec, default_q, elements for later error messages), in
    named steps: the XML, the links, the joints and their tree, the
    transmissions, the ``<trackleg>`` extension, the spec."""
    root = _parse_xml(text, src)
    robot_name = _attr(src, root, "name", "the robot name")
    link_els, links = _read_links(src, root)
    joint_els = root.find_all("joint")
    joints = _read_joints(src, joint_els, link_els)
    base = _check_tree(src, link_els, joints, joint_els)
    joints = _parse_transmissions(src, root, joints)
    ext = _Extension(src, root, link_els).read()
    try:
        spec = RobotSpec(
            name=robot_name,
            links=tuple(links),
            joints=tuple(joints),
            wheels=tuple(ext.wheels),
            ellipses=tuple(ext.ellipses),
            rods=tuple(ext.rods),
            base=base,
            base_torque_limit=ext.base_torque,
            track_model=ext.track_model,
            terrain=ext.terrain,
            default_mode=tuple(ext.mode),
            parameters=tuple(ext.params),
        )
    except ValueError as exc:
        raise src.error(root, str(exc)) from None
    return spec, ext.default_q, ext.elements


def _read_links(src: _Source, root: _El) -> tuple[dict[str, _El], list[Link]]:
    link_els: dict[str, _El] = {}
    links = []
    for el in root.find_all("link"):
        lk = _parse_link(src, el)
        if lk.name in link_els:
            raise src.error(
                el, f"duplicate link name {lk.name!r} (first on line {link_els[lk.name].line})"
            )
        link_els[lk.name] = el
        links.append(lk)
    if not links:
        raise src.error(root, "no <link>; a robot needs at least one link (its floating base)")
    return link_els, links


def _read_joints(src: _Source, joint_els: list[_El], link_els: dict[str, _El]) -> list[Joint]:
    joints, seen = [], {}
    for el in joint_els:
        j = _parse_joint(src, el, link_els)
        if j.name in seen:
            raise src.error(
                el, f"duplicate joint name {j.name!r} (first on line {seen[j.name].line})"
            )
        seen[j.name] = el
        joints.append(j)
    return joints


class _Extension:
    """The ``<trackleg>`` element, read in steps (:meth:`read`): its header
    (version, track model, children, base torque), the contact shapes, the
    terrain, the default mode, the default coordinates, the parameters.
    Without the element every field keeps its default."""

    def __init__(self, src: _Source, root: _El, link_els: dict[str, _El]):
        self.src, self.root, self.link_els = src, root, link_els
        self.el = _one(src, root, "trackleg", False, "")
        self.wheels: list[Wheel] = []
        self.ellipses: list[EllipseShape] = []
        self.rods: list[Rod] = []
        self.terrain = RobotSpec.__dataclass_fields__["terrain"].default
        self.mode: list[tuple[str, str]] = []
        self.default_q: dict[str, float] = {}
        self.params: list[tuple[str, float]] = []
        self.base_torque, self.track_model = 0.0, "paper"
        self.contact_names: dict[str, _El] = {}
        self.elements: dict[str, Any] = {"contact": [], "default_q": {}, "trackleg": self.el,
                                         "root": root}

    def read(self) -> _Extension:
        if self.el is not None:
            self._read_header()
            self._read_shapes()
            self._read_terrain()
            self._read_default_mode()
            self._read_default_q()
            self._read_parameters()
        return self

    def _read_header(self) -> None:
        src, ext = self.src, self.el
        ver = ext.attrib.get("version", EXTENSION_VERSION).strip()
        if ver != EXTENSION_VERSION:
            raise src.error(
                ext,
                f"version={ver!r} is not accepted; this reader knows version {EXTENSION_VERSION!r}",
            )
        self.track_model = ext.attrib.get("track_model", "paper").strip()
        if self.track_model not in TRACK_MODELS:
            raise src.error(
                ext, f"track_model={self.track_model!r} is not accepted; accepted: {TRACK_MODELS}"
            )
        for c in ext.children:
            if c.tag not in _TRACKLEG_CHILDREN:
                raise src.error(
                    c, f"unknown element <{c.tag}>; <trackleg> accepts {list(_TRACKLEG_CHILDREN)}"
                )
        bt = _one(src, ext, "base_torque", False, "")
        if bt is not None:
            self.base_torque = _num(src, bt, "effort", positive=True, unit="N m")

    def _link_of(self, c: _El) -> str:
        ln = _attr(self.src, c, "link", "the link it is attached to")
        if ln not in self.link_els:
            raise self.src.error(
                c, f"link {ln!r} is not a <link> of this robot; known links: {list(self.link_els)}"
            )
        return ln

    def _contact_name(self, c: _El) -> str:
        nm = _attr(self.src, c, "name", "the contact name")
        if nm in self.contact_names:
            raise self.src.error(
                c, f"duplicate contact name {nm!r} (first on line {self.contact_names[nm].line})"
            )
        self.contact_names[nm] = c
        return nm

    def _read_shapes(self) -> None:
        src, ext = self.src, self.el
        for c in ext.find_all("wheel"):
            nm, ln = self._contact_name(c), self._link_of(c)
            self.wheels.append(Wheel(nm, ln, _num(src, c, "radius", positive=True, unit="m")))
        for c in ext.find_all("ellipse"):
            self.ellipses.append(_parse_ellipse(src, c, self._contact_name(c), self._link_of(c)))
        for c in ext.find_all("rod"):
            self.rods.append(Rod(self._link_of(c), _vec(src, c, "start", 2), _vec(src, c, "end", 2)))

    def _read_terrain(self) -> None:
        src = self.src
        ter = _one(src, self.el, "terrain", False, "")
        if ter is None:
            return
        for c in ter.children:
            if c.tag != "vertex":
                raise src.error(
                    c, f"unknown element <{c.tag}>; <terrain> accepts <vertex x= y=>"
                )
        pts = tuple(
            (_num(src, v, "x", unit="m"), _num(src, v, "y", unit="m"))
            for v in ter.find_all("vertex")
        )
        if len(pts) < 2:
            raise src.error(ter, f"has {len(pts)} <vertex>; need at least 2, left to right")
        for i in range(1, len(pts)):
            if pts[i][0] < pts[i - 1][0] or pts[i] == pts[i - 1]:
                raise src.error(
                    ter.find_all("vertex")[i],
                    f"vertex {pts[i]} after {pts[i - 1]}: "
                    "vertices go left to right (x not decreasing), none repeated",
                )
        bad = polyline_problem(pts)
        if bad is not None:
            raise src.error(ter.find_all("vertex")[bad[0]], bad[1])
        self.terrain = pts

    def _read_default_mode(self) -> None:
        src = self.src
        for c in self.el.find_all("contact"):
            nm = _attr(src, c, "name", "a wheel or ellipse name")
            if nm not in self.contact_names:
                raise src.error(
                    c, f"contact {nm!r} is not a <wheel> or <ellipse>; known: {list(self.contact_names)}"
                )
            if nm in dict(self.mode):
                raise src.error(c, f"contact {nm!r} appears twice in the default mode")
            self.mode.append((nm, _attr(src, c, "feature", 'a terrain feature, "seg<i>" or "v<i>"')))
            self.elements["contact"].append(c)

    def _read_default_q(self) -> None:
        src = self.src
        for c in self.el.find_all("default_q"):
            nm = _attr(src, c, "name", "a coordinate name")
            if nm in self.default_q:
                raise src.error(c, f"coordinate {nm!r} appears twice")
            self.default_q[nm] = _num(src, c, "value", unit="m or rad")
            self.elements["default_q"][nm] = c

    def _read_parameters(self) -> None:
        src = self.src
        pnames = set()
        for c in self.el.find_all("parameter"):
            nm = _attr(src, c, "name", "the parameter name")
            if nm in pnames:
                raise src.error(c, f"duplicate parameter {nm!r}")
            pnames.add(nm)
            self.params.append((nm, _num(src, c, "value")))


def _parse_ellipse(src: _Source, c: _El, name: str, link: str) -> EllipseShape:
    a = _num(src, c, "a", positive=True, unit="m, semi-major axis along the link x axis")
    if ("b" in c.attrib) == ("eccentricity" in c.attrib):
        raise src.error(
            c, "give exactly one of b (semi-minor axis, m) and eccentricity (0 <= e < 1)"
        )
    if "b" in c.attrib:
        b = _num(src, c, "b", positive=True, unit="m, semi-minor axis")
        if b > a:
            raise src.error(
                c, f"b={b!r} > a={a!r} is not accepted; need 0 < b <= a (a is the major axis)"
            )
    else:
        e = _num(src, c, "eccentricity", nonnegative=True)
        if not e < 1:
            raise src.error(c, f"eccentricity={e!r} is not accepted; need 0 <= eccentricity < 1")
        b = a * math.sqrt(1.0 - e * e)
    tracked = _bool(src, c, "tracked", False)
    if tracked:
        ti = _num(src, c, "track_inertia", positive=True, unit="kg, I_2 of eq. 14")
        dl = _num(src, c, "drive_limit", default=0.0, nonnegative=True, unit="N; 0 = passive track")
    else:
        for k in ("track_inertia", "drive_limit"):
            if k in c.attrib:
                raise src.error(c, f'{k} is only accepted with tracked="true"')
        ti, dl = 0.0, 0.0
    return EllipseShape(name, link, a, b, tracked, ti, dl)


def parse_urdf(text_or_path: str | os.PathLike) -> tuple[RobotSpec, dict[str, float]]:
    """Read a URDF with the trackleg extension.

    Args:
        text_or_path: URDF text (a string starting with ``<``) or a file path.

    Returns:
        ``(spec, default_q)``: the :class:`RobotSpec` and the default pose
        ``{coordinate: value}`` (m or rad) from ``<default_q>`` elements.

    Raises:
        ValueError: the file is malformed; the message names the file, line
            and element and what is accepted.
    """
    text, name = _read_text(text_or_path)
    spec, q0, _ = _parse(text, _Source(name))
    return spec, q0


def load_urdf(path: str | os.PathLike, track_model: str | None = None):
    """Load a :class:`~trackleg_gym.model.Robot` from a URDF file.

    Args:
        path: the file (or URDF text starting with ``<``).
        track_model: override the file's ``track_model`` (``"paper"`` or
            ``"consistent"``); None keeps the file's.

    Returns:
        The robot, with the file's default pose, terrain and contact mode.

    Raises:
        ValueError: malformed file, unknown default-pose coordinate or
            default-mode feature.
    """
    from .robot import Robot

    text, name = _read_text(path)
    src = _Source(name)
    spec, q0, els = _parse(text, src)
    if track_model is not None:
        if track_model not in TRACK_MODELS:
            raise ValueError(
                f"track_model {track_model!r} is not accepted; use one of {TRACK_MODELS}"
            )
        spec = dataclasses.replace(spec, track_model=track_model)
    try:
        robot = Robot(spec, q0)
    except ValueError as exc:
        raise src.error(els["trackleg"] or els["root"], str(exc)) from None
    for nm, el in els["default_q"].items():
        if nm not in robot.coordinates:
            raise src.error(el, f"coordinate {nm!r} is not one of the robot's: {robot.coordinates}")
    try:
        robot.default_mode()
    except ValueError as exc:
        raise src.error(els["contact"][0] if els["contact"] else els["root"], str(exc)) from None
    return robot


# ---------------------------------------------------------------------------- writing
def _f(x: float) -> str:
    """Shortest text that reads back to the same float."""
    return repr(float(x))


def _sub(parent: ET.Element, tag: str, **attrib: str) -> ET.Element:
    return ET.SubElement(parent, tag, attrib)


def to_urdf_string(
    spec: RobotSpec, default_q: Mapping[str, float] | None = None, comment: str | None = None
) -> str:
    """The URDF text of a spec (see :func:`write_urdf`)."""
    for j in spec.joints:
        if j.actuated and not j.effort_limit > 0:
            raise ValueError(
                f"joint {j.name!r} is actuated with effort_limit {j.effort_limit!r}; "
                "URDF needs effort > 0 (N m) on an actuated joint"
            )
    root = ET.Element("robot", {"name": spec.name})
    if comment:
        root.append(ET.Comment(f" {comment} "))
    for lk in spec.links:
        el = _sub(root, "link", name=lk.name)
        inert = _sub(el, "inertial")
        _sub(inert, "origin", xyz=f"{_f(lk.com[0])} {_f(lk.com[1])} 0", rpy="0 0 0")
        _sub(inert, "mass", value=_f(lk.mass))
        # izz is the planar inertia; ixx = iyy = izz/2 is a thin lamina's (unused on reading)
        half = _f(lk.inertia / 2)
        _sub(inert, "inertia", ixx=half, ixy="0", ixz="0", iyy=half, iyz="0", izz=_f(lk.inertia))
    for j in spec.joints:
        limited = j.lower is not None or j.upper is not None
        el = _sub(root, "joint", name=j.name, type="revolute" if limited else "continuous")
        _sub(el, "parent", link=j.parent)
        _sub(el, "child", link=j.child)
        _sub(
            el,
            "origin",
            xyz=f"{_f(j.origin[0])} {_f(j.origin[1])} 0",
            rpy=f"0 0 {_f(j.origin_angle)}",
        )
        _sub(el, "axis", xyz="0 0 1")
        if limited:
            _sub(
                el,
                "limit",
                effort=_f(j.effort_limit),
                lower=_f(-math.inf if j.lower is None else j.lower),
                upper=_f(math.inf if j.upper is None else j.upper),
            )
        elif j.effort_limit != 0:
            _sub(el, "limit", effort=_f(j.effort_limit))
    for j in spec.joints:
        if j.actuated:
            tr = _sub(root, "transmission", name=f"{j.name}_transmission")
            ET.SubElement(tr, "type").text = "transmission_interface/SimpleTransmission"
            tj = _sub(tr, "joint", name=j.name)
            ET.SubElement(tj, "hardwareInterface").text = "hardware_interface/EffortJointInterface"
            act = _sub(tr, "actuator", name=f"{j.name}_motor")
            ET.SubElement(act, "mechanicalReduction").text = "1"
    ext = _sub(root, "trackleg", version=EXTENSION_VERSION, track_model=spec.track_model)
    if spec.base_torque_limit > 0:
        _sub(ext, "base_torque", effort=_f(spec.base_torque_limit))
    for w in spec.wheels:
        _sub(ext, "wheel", name=w.name, link=w.link, radius=_f(w.radius))
    for e in spec.ellipses:
        at = {"name": e.name, "link": e.link, "a": _f(e.a), "b": _f(e.b)}
        if e.tracked:
            at.update(
                tracked="true", track_inertia=_f(e.track_inertia), drive_limit=_f(e.drive_limit)
            )
        _sub(ext, "ellipse", **at)
    for r in spec.rods:
        _sub(
            ext,
            "rod",
            link=r.link,
            start=f"{_f(r.start[0])} {_f(r.start[1])}",
            end=f"{_f(r.end[0])} {_f(r.end[1])}",
        )
    ter = _sub(ext, "terrain")
    for x, y in spec.terrain:
        _sub(ter, "vertex", x=_f(x), y=_f(y))
    for c, feat in spec.default_mode:
        _sub(ext, "contact", name=c, feature=feat)
    for k, v in (default_q or {}).items():
        _sub(ext, "default_q", name=k, value=_f(v))
    for k, v in spec.parameters:
        _sub(ext, "parameter", name=k, value=_f(v))
    ET.indent(root, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def write_urdf(
    spec: RobotSpec,
    default_q: Mapping[str, float] | None,
    path: str | os.PathLike,
    comment: str | None = None,
) -> Path:
    """Write a spec and its default pose as URDF with the trackleg extension.

    ``parse_urdf`` of the written file returns an equal spec and default pose.

    Args:
        spec: the robot.
        default_q: default pose ``{coordinate: value}`` (m or rad), or None.
        path: output file.
        comment: optional XML comment written under ``<robot>``.

    Returns:
        The path written.

    Raises:
        ValueError: an actuated joint has no positive effort limit.
    """
    p = Path(path)
    p.write_text(to_urdf_string(spec, default_q, comment), encoding="utf-8")
    return p
