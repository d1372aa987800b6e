"""Controller laws by name: the one registry every layer reads (no Drake import).

A law is named in a scenario (``controller.name``), on the command line
(``--controller``, ``--controllers``) and in sweeps. A name resolves, in this
order, to:

1. a built-in law (:data:`BUILTIN`);
2. a name registered in this process with :func:`register_controller`, or in the
   environment variable ``PROJSERVO_CONTROLLERS`` (``name=module:Class`` items
   separated by ``;``), which is how registrations reach the processes that a
   sweep or a benchmark starts (:func:`plugin_environment`);
3. an entry point of the group ``projservo_drake.controllers`` of an installed
   package (``mylaw = mypackage.laws:MyLaw`` in its ``pyproject.toml``);
4. an import path ``package.module:ClassName`` (importlib; the module must be
   importable, e.g. on ``PYTHONPATH``).

The built-ins' names and default gains live here, so scenario validation needs
no Drake; any other law's class is imported to read them (a plugin module may
import Drake: that is its own business). Every failure is a
:class:`~projservo_drake.errors.ScenarioError` whose message starts with the
field it came from.
"""

from __future__ import annotations

import importlib
import inspect
import math
import os
from dataclasses import dataclass, field

from projservo_drake.errors import ScenarioError

#: the entry-point group installed packages use to offer controller blocks
ENTRY_POINT_GROUP = "projservo_drake.controllers"
#: environment variable carrying in-process registrations to child processes
ENV_VAR = "PROJSERVO_CONTROLLERS"
#: the scenario schema's default law (the README's)
DEFAULT_LAW = "direct_two"


@dataclass(frozen=True)
class BuiltinLaw:
    """A law shipped with the package: where its block is and its default gains."""

    # "module:Class" of the controller block.
    target: str
    # Gain name -> default value (1/s unless the block says otherwise).
    default_gains: dict = field(default_factory=dict)
    # One line for tables and `--help`.
    summary: str = ""


_C = "projservo_drake.systems.controllers"

#: the built-in laws, in the order tables list them
BUILTIN: dict[str, BuiltinLaw] = {
    "direct_two": BuiltinLaw(
        f"{_C}.direct:DirectTwo",
        {"translation": 0.5, "rotation": 0.5},
        "the paper's directTWO [28]-[32] (projective model only)",
    ),
    "direct_three": BuiltinLaw(
        f"{_C}.direct:DirectThree",
        {"translation": 0.5, "hinge": 0.5, "planar": 0.5},
        "the paper's directTHREE [26]-[27] (projective model only)",
    ),
    "stacked_pinv": BuiltinLaw(
        f"{_C}.projective_image:StackedPinv",
        {"lambda": 0.5},
        "law (a): pseudo-inverse of the stacked image Jacobians (projective model)",
    ),
    "blockwise_pinv": BuiltinLaw(
        f"{_C}.projective_image:BlockwisePinv",
        {"lambda": 0.5},
        "law (b): mean of the two monocular pseudo-inverse laws (projective model)",
    ),
    "stacked_pinv_calibrated": BuiltinLaw(
        f"{_C}.calibrated:StackedPinvCalibrated",
        {"lambda": 0.5},
        "law (a) with the calibrated cameras and the arm's CAD kinematics",
    ),
    "mono_ibvs": BuiltinLaw(
        f"{_C}.calibrated:MonoIBVS",
        {"lambda": 0.5},
        "monocular IBVS of points, current interaction matrix (calibrated)",
    ),
    "euclidean_points": BuiltinLaw(
        f"{_C}.calibrated:EuclideanPoints",
        {"lambda": 0.5},
        "law (c): servoing of triangulated Euclidean points (calibrated)",
    ),
    "pbvs": BuiltinLaw(
        f"{_C}.calibrated:PBVS",
        {"lambda": 0.5},
        "pose-based servoing from calibrated stereo",
    ),
    "broyden_uvs": BuiltinLaw(
        f"{_C}.uncalibrated:BroydenUVS",
        {
            "lambda": 0.5,
            "explore_speed_deg_s": 20.0,
            "explore_deg": 4.0,
            "explore_px": 15.0,
            "broyden_step": 0.3,
            "min_step_deg": 1.0,
            "damping": 0.001,
            "max_explorations": 3.0,
        },
        "uncalibrated IBVS, image Jacobian explored then Broyden-updated online (no model)",
    ),
    "ibvs_mean": BuiltinLaw(
        f"{_C}.modern:IBVSMean",
        {"lambda": 0.5},
        "stereo IBVS with the mean of current and goal interaction matrices (calibrated)",
    ),
    "vs_2_5d": BuiltinLaw(
        f"{_C}.modern:VS25D",
        {"rotation": 0.5, "translation": 0.5},
        "2 1/2 D servoing: rotation from the face homography, one point and log depth",
    ),
    "partitioned_ibvs": BuiltinLaw(
        f"{_C}.modern:PartitionedIBVS",
        {"lambda": 0.5, "rotation": 0.5, "translation": 0.5, "xy_damping": 0.0},
        "partitioned IBVS: optical-axis roll and depth apart from the other four dof",
    ),
}

_registered: dict[str, str | type] = {}


def builtin_names() -> list[str]:
    """The built-in law names, in table order."""
    return list(BUILTIN)


def register_controller(name: str, block) -> None:
    """Makes ``name`` mean ``block`` in this process and the processes it starts.

    block: a controller class (a :class:`~projservo_drake.systems.controllers.ControllerBlock`
    subclass, or a LeafSystem with the block's ports) or its import path
    ``"module:Class"``. Child processes (sweep and benchmark runs, Dask
    workers) import the class by its module and name, so it must be defined
    in an importable module, not in ``__main__`` or a notebook cell:
    :func:`check_importable` says so before a sweep starts.
    """
    if not isinstance(name, str) or not name or ":" in name or "=" in name or ";" in name:
        raise ScenarioError(f"register_controller: not a law name: {name!r}")
    if name in BUILTIN:
        raise ScenarioError(f"register_controller: '{name}' is a built-in law")
    if not isinstance(block, (str, type)):
        raise ScenarioError(f"register_controller: {name}: expected a class or 'module:Class'")
    _registered[name] = block


def unregister_controller(name: str) -> None:
    """Forgets an in-process registration (for tests and notebooks)."""
    _registered.pop(name, None)


def folder_name(name: str) -> str:
    """A file-system-friendly form of a law name (``pkg.mod:Class`` -> ``pkg.mod.Class``)."""
    return name.replace(":", ".").replace("/", "_")


def target_of(cls: type) -> str:
    """The import path ``module:Class`` of a class."""
    return f"{cls.__module__}:{cls.__qualname__}"


def label_of(cls: type) -> str:
    """The name a block class passed as such is known by: its own ``name`` attribute, else the
    class name (the controller block's ``law_name``)."""
    own = cls.__dict__.get("name")
    return own if isinstance(own, str) and own else cls.__name__


def scenario_name_of(cls: type) -> str:
    """What ``controller.name`` reproduces a block class passed as such: the name it is
    registered under, else its import path."""
    for name, block in _registered.items():
        if block is cls or block == target_of(cls):
            return name
    return target_of(cls)


def _environment_registrations() -> dict[str, str]:
    out = {}
    for item in os.environ.get(ENV_VAR, "").split(";"):
        name, sep, target = item.partition("=")
        if sep and name.strip() and target.strip():
            out[name.strip()] = target.strip()
    return out


def plugin_environment(names=()) -> dict[str, str]:
    """Environment entries that carry this process's registrations to a child process.

    names: the laws the child will run (default: every registration).
    """
    regs = {**_environment_registrations()}
    for name, block in _registered.items():
        regs[name] = block if isinstance(block, str) else target_of(block)
    if names:
        regs = {k: v for k, v in regs.items() if k in set(names)}
    return {ENV_VAR: ";".join(f"{k}={v}" for k, v in regs.items())} if regs else {}


def _entry_points() -> dict[str, str]:
    from importlib.metadata import entry_points

    try:
        eps = entry_points(group=ENTRY_POINT_GROUP)
    except Exception:  # a broken distribution's metadata must not hide the built-ins
        return {}
    return {ep.name: ep.value for ep in eps}


def is_import_path(name: str) -> bool:
    """Whether ``name`` has the form ``package.module:ClassName``."""
    module, sep, attr = name.partition(":")
    return bool(sep and module and attr) and all(
        part.isidentifier() for part in [*module.split("."), *attr.split(".")]
    )


def resolve(name, *, field_name: str = "controller.name") -> str | type:
    """The class or the ``module:Class`` target that ``name`` stands for."""
    if not isinstance(name, str) or not name.strip():
        raise ScenarioError(f"{field_name}: no controller named (known: {', '.join(BUILTIN)})")
    if name in BUILTIN:
        return BUILTIN[name].target
    if name in _registered:
        return _registered[name]
    env = _environment_registrations()
    if name in env:
        return env[name]
    eps = _entry_points()
    if name in eps:
        return eps[name]
    if is_import_path(name):
        return name
    others = sorted(set(_registered) | set(env) | set(eps))
    extra = f"; registered: {', '.join(others)}" if others else ""
    raise ScenarioError(
        f"{field_name}: unknown controller '{name}' (built-in: {', '.join(BUILTIN)}{extra}; "
        "or a plugin as package.module:ClassName)"
    )


def _import(target: str, name: str, field_name: str) -> type:
    return import_target(target, where=field_name, what=f"controller '{name}'")


def import_target(target: str, *, where: str, what: str):
    """The object that ``target`` (``package.module:Attr``) names; a ScenarioError starting
    with ``where`` and naming ``what`` when its module cannot be imported or lacks it (a laws'
    and a scenario's ``extend`` entries, projservo_drake/extensions.py)."""
    module_name, _, attr = target.partition(":")
    try:
        obj = importlib.import_module(module_name)
    except Exception as e:  # ImportError, SyntaxError, or anything the module raises
        msg = str(e).splitlines()[0] if str(e) else ""
        hint = ""
        if isinstance(e, ModuleNotFoundError) and e.name == module_name.partition(".")[0]:
            # the projservo command does not search the working directory (Python's -m and
            # -c do): say where the module must be
            hint = (
                " (the module's folder must be on sys.path: e.g. PYTHONPATH=. when it is in "
                "the working directory)"
            )
        raise ScenarioError(
            f"{where}: cannot import the module of {what} ({target}): "
            f"{type(e).__name__}: {msg}{hint}"
        ) from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ScenarioError(f"{where}: {what}: module {module_name} has no {attr}")
        obj = getattr(obj, part)
    return obj


def load_class(name, *, field_name: str = "controller.name") -> type:
    """The block class of law ``name``; checks that it can be a controller block.

    A controller class is a LeafSystem (a ControllerBlock subclass, or any
    LeafSystem with the block's ports, which the diagram wraps in
    :class:`~projservo_drake.systems.controllers.LeafSystemController`) or a
    Diagram with those ports; its constructor takes the keywords ``setup`` and
    ``config``, or no argument at all.
    """
    target = resolve(name, field_name=field_name)
    cls = _import(target, name, field_name) if isinstance(target, str) else target
    return check_class(cls, name, field_name=field_name)


def check_class(cls, name, *, field_name: str = "controller.name") -> type:
    """``cls`` if it can be a controller block (as :func:`load_class` checks a named one: a Drake
    System with a usable constructor, a ControllerBlock that implements ``compute``, finite
    ``default_gains``); ScenarioError naming ``field_name`` and ``name`` otherwise."""
    if not inspect.isclass(cls):
        raise ScenarioError(f"{field_name}: controller '{name}' is not a class ({cls!r})")
    if not _is_drake_system(cls):
        raise ScenarioError(
            f"{field_name}: controller '{name}' ({target_of(cls)}) is not a Drake System "
            "(subclass projservo_drake.ControllerBlock)"
        )
    constructor_style(cls, name, field_name=field_name)
    _check_implements_a_law(cls, name, field_name)
    gains = getattr(cls, "default_gains", {})
    if not isinstance(gains, dict) or not all(
        isinstance(k, str) and _finite(v) for k, v in gains.items()
    ):
        raise ScenarioError(
            f"{field_name}: controller '{name}': default_gains must map names to finite numbers"
        )
    return cls


def _check_implements_a_law(cls: type, name: str, field_name: str) -> None:
    """A ControllerBlock subclass must define ``compute`` (or one of the block's lower hooks,
    ``compute_in``, ``compute_step``): the base's raises NotImplementedError, which would stop
    the arm at the first frame of every run."""
    mro = cls.__mro__
    base = next(
        (i for i, k in enumerate(mro)
         if k.__name__ == "ControllerBlock" and k.__module__.startswith("projservo_drake.")),
        None,
    )  # fmt: skip
    if base is None:
        return
    hooks = ("compute", "compute_in", "compute_step", "_update")
    if not any(h in k.__dict__ for k in mro[:base] for h in hooks):
        raise ScenarioError(
            f"{field_name}: controller '{name}' ({target_of(cls)}) does not implement "
            "compute(obs, goal, q) (a ControllerBlock subclass returns the joint velocity there)"
        )


def _is_drake_system(cls: type) -> bool:
    """Whether ``cls`` derives from a Drake System (read from its bases; no Drake import)."""
    return any(
        k.__module__.startswith("pydrake.systems")
        and k.__name__ in ("System", "LeafSystem", "Diagram")
        for k in cls.__mro__
    )


def constructor_style(cls: type, name: str, *, field_name: str = "controller.name") -> str:
    """``"setup_config"`` (``cls(setup=, config=)``) or ``"plain"`` (``cls()``)."""
    try:
        sig = inspect.signature(cls.__init__)
    except (TypeError, ValueError):
        return "setup_config"
    params = list(sig.parameters.values())[1:]
    names = {p.name for p in params}
    var_kw = any(p.kind == p.VAR_KEYWORD for p in params)
    if {"setup", "config"} <= names or var_kw:
        required = [
            p.name
            for p in params
            if p.default is p.empty
            and p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)
            and p.name not in ("setup", "config")
        ]
        if required:
            raise ScenarioError(
                f"{field_name}: controller '{name}': the constructor needs {required[0]!r}; a "
                "controller block is built as Class(setup=..., config=...)"
            )
        return "setup_config"
    required = [
        p.name
        for p in params
        if p.default is p.empty and p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)
    ]
    if required:
        raise ScenarioError(
            f"{field_name}: controller '{name}': wrong constructor ({cls.__qualname__}"
            f"{sig}); a controller block is built as Class(setup=..., config=...)"
        )
    return "plain"


def default_gains(name) -> dict:
    """The default gains of law ``name`` (imports a plugin's class to read them)."""
    if name in BUILTIN:
        return dict(BUILTIN[name].default_gains)
    return dict(getattr(load_class(name), "default_gains", {}))


def _installed(target: str) -> bool:
    """Whether the top-level package of a ``package.module:Class`` target can be found."""
    import importlib.util

    top = target.partition(":")[0].partition(".")[0]
    try:
        return importlib.util.find_spec(top) is not None
    except (ImportError, ValueError):
        return False


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def validate_controller(name, gains_by_law) -> None:
    """Checks a scenario's law name and its ``controller.gains`` (names and values).

    gains_by_law: ``{law: {gain: value}}``. A law in it that is not the one
    that runs is checked too (its gains are kept for ``--controller`` switches), but the
    gains of a plugin whose module is not installed here are checked for their values only
    (a scenario that carries them still runs the other laws).
    """
    if name not in BUILTIN:
        load_class(name)
    if not isinstance(gains_by_law, dict):
        raise ScenarioError("controller.gains: expected a mapping {law: {gain: value}}")
    for law, gains in gains_by_law.items():
        where = f"controller.gains.{law}"
        if law != name and is_import_path(law) and not _installed(law):
            known = None  # a plugin not installed here, not the law that runs: values only
        else:
            try:
                known = default_gains(law)
            except ScenarioError as e:
                detail = str(e).split(": ", 1)[-1]
                raise ScenarioError(f"{where}: {detail}") from None
        if not isinstance(gains, dict):
            raise ScenarioError(f"{where}: expected a mapping {{gain: value}}")
        for k, v in gains.items():
            if known is not None and k not in known:
                names = ", ".join(sorted(known)) or "none"
                raise ScenarioError(f"{where}.{k}: not a gain of {law} (known: {names})")
            if not _finite(v) or v < 0:
                raise ScenarioError(f"{where}.{k}: must be a finite number >= 0, got {v!r}")


def check_importable(name) -> None:
    """Refuses a law that child processes could not import (defined in ``__main__``)."""
    target = resolve(name)
    if not isinstance(target, str):
        target = target_of(target)
    module = target.partition(":")[0]
    if module == "__main__" or "<locals>" in target:
        raise ScenarioError(
            f"--controllers: '{name}' is defined in {module} ({target}); the processes a sweep "
            "starts import laws by module: move it to an importable module"
        )
