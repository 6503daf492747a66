"""The layers of the code base, written once.

A module may import from its own layer and from the layers beneath it
(``below``, transitively), never from a higher one or a sibling: the planner
and the simulator both sit on the robot layer and do not know each other; the
training layer is the first that sees both. The ``trackleg`` command
(``trackleg_cli``) is above every layer and collects each layer's
``register(subparsers)``; a higher layer reaches into a lower one through a
hook the lower one offers (the env renderer's policy loader, the demo's
steps), never the other way.

``tests/test_layers.py`` walks every module's imports with ``ast`` (module
level and inside functions) and checks them against this table and for cycles;
the README's layout table lists the same layers in this order.

This module imports nothing of the package.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["LAYERS", "Layer", "allowed", "layer_of", "layout_table"]


@dataclass(frozen=True)
class Layer:
    name: str
    modules: tuple[str, ...]  # module name prefixes (a dotted prefix matches the module and its submodules)
    below: tuple[str, ...]  # the layers directly beneath (imports may go to these and theirs)
    owns: str  # one line for the README's layout table


# lowest first
LAYERS: tuple[Layer, ...] = (
    Layer("geometry", ("trackleg_gym.geometry", "trackleg_gym.errors", "trackleg_gym.layers"), (),
          "curves (circle, ellipse σ/μ, segments), named error types, this layer table"),
    Layer("terrain", ("trackleg_gym.terrain",), ("geometry",),
          "polyline terrain and gap functions"),
    Layer("model", ("trackleg_gym.model",), ("terrain",),
          "specs, the symbolic multibody model and contacts, URDF"),
    Layer("robots", ("trackleg_gym.robots", "trackleg_gym.render", "trackleg_gym.cli_model"), ("model",),
          "the robot registry (one RobotEntry per robot: builder, URDF, env, planner and expert tasks), "
          "the catalog, drawing, the robots/render-robot/demo commands"),
    Layer("sim", ("trackleg_gym.sim",), ("robots",),
          "the analytic simulator"),
    Layer("envs", ("trackleg_gym.envs", "trackleg_gym"), ("sim",),
          "Gymnasium environments, batched VectorEnv, SB3 adapter, env registration"),
    Layer("planners", ("planners",), ("robots",),
          "direct-collocation planner and the Table I tasks (not the simulator or the envs)"),
    Layer("training", ("training",), ("envs", "planners"),
          "demonstrations, BC, DAgger, RL, the expert controller, evaluation"),
    Layer("cli", ("trackleg_cli",), ("training",),
          "the `trackleg` command: collects each layer's `register(subparsers)`, argument checks"),
)

_BY_NAME = {lay.name: lay for lay in LAYERS}


def layer_of(module: str) -> Layer | None:
    """The layer of a dotted module name (longest matching prefix), or None
    for a module outside the package (numpy, casadi, ...)."""
    best, n = None, -1
    for lay in LAYERS:
        for prefix in lay.modules:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > n:
                best, n = lay, len(prefix)
    return best


def _reach(name: str) -> set[str]:
    out, todo = set(), [name]
    while todo:
        for b in _BY_NAME[todo.pop()].below:
            if b not in out:
                out.add(b)
                todo.append(b)
    return out


def allowed(importer: str, imported: str) -> bool:
    """Whether module ``importer`` may import module ``imported``."""
    a, b = layer_of(importer), layer_of(imported)
    if a is None or b is None or a is b:
        return True
    return b.name in _reach(a.name)


def layout_table() -> str:
    """The README's layout table (``python -m trackleg_gym.layers`` prints it)."""
    rows = ["| layer | modules | may import | owns |", "|---|---|---|---|"]
    for lay in LAYERS:
        mods = ", ".join(f"`{m.replace('.', '/')}`" for m in lay.modules)
        below = ", ".join(lay.below) or "-"
        rows.append(f"| `{lay.name}` | {mods} | {below} | {lay.owns} |")
    return "\n".join(rows)


if __name__ == "__main__":  # pragma: no cover
    print(layout_table())
