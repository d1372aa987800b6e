"""Scenario files: typed dataclasses, loading, overrides and validation.

A scenario YAML describes one closed-loop experiment: models, stereo rig,
sensor, task, controller, arm interface and timing. It is parsed with
``pydrake.common.yaml.yaml_load_typed`` into :class:`Scenario`, so an unknown
key or a wrong type is rejected; :func:`validate` then checks ranges and files.
Every problem raises :class:`~projservo_drake.errors.ScenarioError` whose
message starts with the dotted name of the field.
"""

import dataclasses
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from projservo_drake.control.direct import FUSED_VISIBILITY_MARGIN
from projservo_drake.control.finish import DEFAULT_FINISH, FINISH_MODES
from projservo_drake.errors import ScenarioError
from projservo_drake.laws import DEFAULT_LAW, validate_controller
from projservo_drake.projective.structure_fit import RECONSTRUCTIONS

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
PACKAGE_NAME = "projservo_models"


@dataclass
class ModelsConfig:
    # The 6-dof arm (URDF or SDFormat); its base link is welded to the world.
    arm: str = f"package://{PACKAGE_NAME}/arm/arm.urdf"
    # Name of the arm's base link and of its flange frame.
    arm_base: str = "base_link"
    arm_flange: str = "flange"
    # The tool welded to the flange: markers are frames `marker_K`, the face
    # is the frame `face` (origin at its centre, z along the outward normal).
    tool: str = f"package://{PACKAGE_NAME}/tool/tool.sdf"
    tool_body: str = "tool"
    # Number of tool markers that lie on the face (the first ones); the others
    # stand off the face plane.
    face_markers: int = 6
    # Visual-only camera body drawn at each camera pose.
    camera_body: str = f"package://{PACKAGE_NAME}/rig/camera.sdf"


@dataclass
class RigConfig:
    # Midpoint of the two optical centres, world frame (m).
    position: list[float] = field(default_factory=lambda: [1.45, 0.1, 0.95])
    # Point both cameras look at (toe-in), world frame (m).
    look_at: list[float] = field(default_factory=lambda: [0.68, 0.1, 0.7])
    # Distance between the optical centres (m).
    baseline: float = 0.3
    # Focal length (pixels); the principal point is the image centre.
    focal_px: float = 800.0
    # Image size (pixels).
    width: int = 640
    height: int = 480


@dataclass
class SensorConfig:
    # "ideal": projected marker centres; "rendered": VTK-rendered images and an
    # OpenCV colour-blob detector (same output).
    kind: str = "ideal"
    # Frame rate (Hz).
    rate_hz: float = 25.0
    # Frames between capture and delivery (>= 0).
    latency_frames: int = 1
    # Standard deviation of Gaussian pixel noise (px).
    noise_px: float = 0.0
    # Seed of the pixel noise.
    seed: int = 0


@dataclass
class GoalConfig:
    # Rotation of the tool about an axis through the face centre (deg).
    angle_deg: float = 180.0
    # Axis direction, expressed in `frame` ("rig": z is the rig's roll axis).
    axis: list[float] = field(default_factory=lambda: [0.0, 0.0, 1.0])
    # Translation of the face centre (m), expressed in `frame`.
    translation: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # "rig" or "world".
    frame: str = "rig"
    # Whether the goal images carry the sensor's pixel noise.
    noisy_goal_images: bool = True
    # Number of static goal frames averaged into the goal images.
    frames: int = 1


@dataclass
class TaskConfig:
    # Start joint configuration (deg).
    start_q_deg: list[float] = field(default_factory=lambda: [2.1, 30.3, 90.9, -35.6, -97.7, 22.1])
    goal: GoalConfig = field(default_factory=GoalConfig)


@dataclass
class IdentificationConfig:
    # A saved projective arm model (from `projservo identify`); empty: identify
    # on site, in the simulated world, before the task starts.
    model: str = ""
    # Home configuration Q0 of the trial motions (deg); empty: the task start.
    home_q_deg: list[float] = field(default_factory=list)
    # Trial angles of each joint (deg, both signs), one joint at a time.
    trial_angles_deg: list[float] = field(default_factory=lambda: [-20.0, -10.0, 10.0, 20.0])
    # Pixel noise during identification (px); negative: the sensor's noise.
    noise_px: float = -1.0
    # Seed of the identification pixel noise.
    seed: int = 1
    # Time to reach a trial pose (s) and to settle there before the capture (s).
    move_s: float = 0.6
    settle_s: float = 0.4
    # Reuse a cached model identified with the same rig, arm, tool and settings.
    cache: bool = True


@dataclass
class TrajectoryConfig:
    # Profile mu of the feed-forward reference: "exponential" or "linear".
    profile: str = "exponential"
    # Order: "simultaneous", "translation-first", "rotation-first", "planar-first".
    order: str = "simultaneous"
    # Time constant (exponential) or duration (linear) t* of the profile (s).
    t_star_s: float = 2.0
    # Feed-forward along the profile plus feed-back (true), or feed-back only.
    feed_forward: bool = False
    # Delay the translation or the hinge so that the face stays visible.
    visibility_coupling: bool = True
    # Marker used as the centre A_c; -1: the centroid of the face markers.
    centre_marker: int = -1
    # Markers whose detections miss the model's prediction at the measured joints
    # by more than this (px) are left out of the partition (outliers); 0: off.
    prediction_gate_px: float = 25.0
    # directTWO's visibility guard (with visibility_coupling): the fraction of the face's
    # present side of each camera that the fused rotation must keep, in [0, 1).
    fused_visibility_margin: float = FUSED_VISIBILITY_MARGIN
    # Estimator of the current and the target points: "structure" (the identified marker
    # structure fitted as one projective displacement to both images), "triangulation"
    # (every marker alone, the paper's), or "auto": structure with a finishing stage
    # (controller.finish), triangulation without.
    reconstruction: str = "auto"


@dataclass
class ControllerConfig:
    # Controller block: a built-in law's name (README "Controller blocks"), a name
    # registered with projservo_drake.register_controller or by an installed
    # package's entry point, or a plugin's import path "package.module:ClassName".
    name: str = DEFAULT_LAW
    # Gains per controller block, by the block's name, then by gain name (each
    # block documents its gains; missing ones take the block's defaults), e.g.
    # {direct_two: {translation: 0.5, rotation: 0.5}, stacked_pinv: {lambda: 0.5}}.
    gains: dict[str, dict[str, float]] = field(default_factory=dict)
    # Joint-speed limit (deg/s) applied by uniform scaling; 0 = the arm's own limits.
    joint_speed_limit_deg_s: float = 0.0
    # Computation delay after the frame is delivered (s).
    delay_s: float = 0.001
    # The direct laws' finishing stage (projservo_drake.control.finish): "image" hands the
    # motion over, near the goal, to the stacked image-based law on the identified model
    # (gain finish_gain); "none": the paper's law alone, as published.
    finish: str = DEFAULT_FINISH
    # Near the goal: remaining fused rotation (deg) and image distance of a face marker from
    # its target (px) at which the hand-over engages ...
    finish_rotation_deg: float = 4.0
    finish_image_px: float = 8.0
    # ... the factor on both above which it releases (> 1, hysteresis) ...
    finish_release: float = 2.0
    # ... and the time (s) its weight takes from 0 to 1.
    finish_ramp_s: float = 1.0
    # Gain (1/s) of the finishing stage's image-based law.
    finish_gain: float = 1.0


@dataclass
class ArmInterfaceConfig:
    # "dynamic": the 1 kHz MultibodyPlant, its joints tracking the integrated command with
    # Drake's InverseDynamicsController; "kinematic": the joints follow the held command
    # exactly (integrated in closed form between frames, joint limits respected), no
    # plant stepping: every law and sensor runs unchanged, much faster (regression sweeps).
    kind: str = "dynamic"
    # Inverse-dynamics tracking gains of the joint-velocity interface (dynamic only).
    kp: float = 400.0
    kd: float = 40.0
    ki: float = 0.0


@dataclass
class ConvergenceConfig:
    # Every marker within this many pixels of its goal, in both images.
    image_tol_px: float = 1.0
    # ... and within this distance in space (mm) ...
    marker_tol_mm: float = 2.0
    # ... held for this long (s).
    hold_s: float = 1.0
    # End the simulation once converged (saves time in sweeps).
    stop_when_converged: bool = True


@dataclass
class FaultsConfig:
    """Fault injection for robustness sweeps; every knob defaults to off.

    Pixel noise and latency live in ``sensor`` (``noise_px``, ``latency_frames``)
    and identification noise in ``identification.noise_px``.
    """

    # Probability that a stereo frame is dropped: the sensor makes no new
    # capture and keeps delivering the previous one.
    drop_prob: float = 0.0
    # Probability that a detected marker's pixel in one camera is replaced by a
    # wrong point (uniform in the image).
    outlier_prob: float = 0.0
    # Seed of the dropped frames and outliers (drawn per frame, like the noise).
    seed: int = 0
    # Rig bump after identification: camera `bump_camera` (1 or 2) is moved by
    # `bump_translation_m` (m) and turned by the rotation vector
    # `bump_rotation_deg` (deg), both in its optical frame. The task's world has
    # the bumped camera; the identified model and the calibration do not.
    bump_camera: int = 2
    bump_translation_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    bump_rotation_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Time constant (s) of a first-order lag of the joints' velocity tracking
    # (on the command, before integration); 0: none.
    joint_lag_s: float = 0.0


@dataclass
class Scenario:
    """One closed-loop experiment: the models, the rig, the sensor, the task, the
    identification, the trajectories, the law and its gains, the arm interface, convergence,
    faults, timing and diagram extensions (each field's meaning and accepted values:
    ``projservo scenario --defaults``). Load one with :func:`load_scenario` (a YAML file in
    ``diagrams/``, ``dotted.key=value`` overrides); :func:`validate` checks one changed in
    Python."""

    # A short name, written to metrics.json.
    name: str = "unnamed"
    models: ModelsConfig = field(default_factory=ModelsConfig)
    rig: RigConfig = field(default_factory=RigConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    identification: IdentificationConfig = field(default_factory=IdentificationConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    arm_interface: ArmInterfaceConfig = field(default_factory=ArmInterfaceConfig)
    convergence: ConvergenceConfig = field(default_factory=ConvergenceConfig)
    faults: FaultsConfig = field(default_factory=FaultsConfig)
    # Simulated duration (s).
    duration_s: float = 20.0
    # Plant (and velocity-interface) step (s).
    plant_step_s: float = 0.001
    # Diagram extensions of one's own: import paths "package.module:function" of callbacks
    # function(builder, loop), called in order before the closed loop is built (a sensor model,
    # a filter, a logger; projservo_drake/extensions.py). Every process that runs the scenario
    # applies them (a sweep's runs and workers too).
    extend: list[str] = field(default_factory=list)


def _set_dotted(tree: dict, key: str, value) -> None:
    parts = key.split(".")
    node = tree
    for i, p in enumerate(parts[:-1]):
        child = node.get(p) if isinstance(node, dict) else None
        if child is None:
            child = {}
            node[p] = child
        if not isinstance(child, dict):
            raise ScenarioError(f"{'.'.join(parts[: i + 1])}: is not a mapping, cannot set {key}")
        node = child
    node[parts[-1]] = value


def _check_keys(tree, schema, prefix: str) -> None:
    """Rejects unknown keys with their full dotted name (before typed loading)."""
    fields = {f.name: f for f in dataclasses.fields(schema)}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if key not in fields:
            known = ", ".join(fields)
            raise ScenarioError(f"{name}: unknown key (known here: {known})")
        sub = _dataclass_type(fields[key].type)
        if sub is not None:
            if not isinstance(value, dict):
                raise ScenarioError(f"{name}: expected a mapping, got {_describe(value)}")
            _check_keys(value, sub, f"{name}.")


def _dataclass_type(t):
    t = _resolve(t)
    return t if dataclasses.is_dataclass(t) else None


def _resolve(t):
    if isinstance(t, str):
        t = eval(t, globals())  # annotations of this module only
    return t


#: Limits of a scenario file: nesting (a scenario needs 4 levels), YAML aliases (they can
#: multiply a small file into a huge tree) and size.
MAX_YAML_DEPTH = 8
MAX_YAML_ALIASES = 20
MAX_SCENARIO_BYTES = 1 << 20


def _where(mark, source: str) -> str:
    return f"line {mark.line + 1}, column {mark.column + 1} of {source}"


def read_scenario_text(path) -> str:
    """The text of a scenario file; ScenarioError for a folder, binary or non-UTF-8 data."""
    path = Path(path)
    if path.is_dir():
        raise ScenarioError(f"scenario: {path} is a directory, not a scenario file")
    if not path.exists():
        raise ScenarioError(f"scenario: file not found: {path}")
    if not path.is_file():
        raise ScenarioError(f"scenario: {path} is not a regular file")
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_SCENARIO_BYTES + 1)
    except OSError as e:
        raise ScenarioError(f"scenario: cannot read {path}: {e.strerror}") from None
    if len(data) > MAX_SCENARIO_BYTES:
        raise ScenarioError(f"scenario: {path} is larger than {MAX_SCENARIO_BYTES >> 20} MB")
    if b"\x00" in data:
        raise ScenarioError(
            f"scenario: {path} is binary, not YAML text (a NUL byte at offset {data.index(0)})"
        )
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(
            f"scenario: {path} is not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start})"
        ) from None


def _check_duplicates(root, source: str) -> None:
    """Rejects a key given twice in one mapping (YAML's last-one-wins would hide it)."""
    stack = [(root, "")]
    while stack:
        node, prefix = stack.pop()
        if isinstance(node, yaml.MappingNode):
            seen = {}
            for key, value in node.value:
                name = f"{prefix}{key.value}" if isinstance(key, yaml.ScalarNode) else prefix
                if isinstance(key, yaml.ScalarNode):
                    if key.value in seen:
                        raise ScenarioError(
                            f"{name}: duplicate key at {_where(key.start_mark, source)} "
                            f"(first at line {seen[key.value].line + 1})"
                        )
                    seen[key.value] = key.start_mark
                stack.append((value, f"{name}."))
        elif isinstance(node, yaml.SequenceNode):
            stack.extend((v, prefix) for v in node.value)


def parse_yaml(text: str, source: str = "the scenario"):
    """YAML text to Python data, refusing what a scenario never needs.

    Duplicate keys, nesting deeper than :data:`MAX_YAML_DEPTH`, more than
    :data:`MAX_YAML_ALIASES` aliases; syntax errors give their line and column.
    """
    try:
        # The event stream first (PyYAML's parser is iterative): depth and aliases are
        # checked before anything recursive sees the document.
        depth = aliases = 0
        for ev in yaml.parse(text, Loader=yaml.SafeLoader):
            if isinstance(ev, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
                depth += 1
                if depth > MAX_YAML_DEPTH:
                    raise ScenarioError(
                        f"scenario: nested too deep (more than {MAX_YAML_DEPTH} levels) at "
                        f"{_where(ev.start_mark, source)}"
                    )
            elif isinstance(ev, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
                depth -= 1
            elif isinstance(ev, yaml.AliasEvent):
                aliases += 1
                if aliases > MAX_YAML_ALIASES:
                    raise ScenarioError(
                        f"scenario: more than {MAX_YAML_ALIASES} YAML aliases (*name) at "
                        f"{_where(ev.start_mark, source)}"
                    )
        loader = yaml.SafeLoader(text)
        try:
            node = loader.get_single_node()
            if node is None:
                return None
            _check_duplicates(node, source)
            return loader.construct_document(node)
        finally:
            loader.dispose()
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = _where(mark, source) if mark is not None else source
        what = e.problem or e.context or type(e).__name__
        raise ScenarioError(f"scenario: not valid YAML at {where}: {what}") from None
    except yaml.YAMLError as e:
        raise ScenarioError(f"scenario: not valid YAML in {source}: {e}") from None


def _describe(value) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return repr(value) if len(value) < 40 else f"a string ({len(value)} characters)"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "a mapping"
    return type(value).__name__


def _type_problem(t, value, name: str):
    """(dotted name, message) of the first value that does not fit type ``t``, or None."""

    def number(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    t = _resolve(t)
    origin = getattr(t, "__origin__", None)
    if t is float and not number(value):
        return name, f"expected a number, got {_describe(value)}"
    if t is int and (not isinstance(value, int) or isinstance(value, bool)):
        return name, f"expected an integer, got {_describe(value)}"
    if t is bool and not isinstance(value, bool):
        return name, f"expected true or false, got {_describe(value)}"
    if t is str and not isinstance(value, str):
        return name, f"expected a string, got {_describe(value)}"
    if origin is list and t.__args__[0] is str:
        if not isinstance(value, list):
            return name, f"expected a list of strings, got {_describe(value)}"
        for k, v in enumerate(value):
            if not isinstance(v, str):
                return name, f"expected a list of strings, item {k} is {_describe(v)}"
    elif origin is list:
        if not isinstance(value, list):
            return name, f"expected a list of numbers, got {_describe(value)}"
        for k, v in enumerate(value):
            if not number(v):
                return name, f"expected a list of numbers, item {k} is {_describe(v)}"
    if origin is dict:
        inner = t.__args__[1]
        if not isinstance(value, dict):
            return name, f"expected a mapping, got {_describe(value)}"
        for k, v in value.items():
            if not isinstance(k, str):
                return name, f"keys must be names, got {_describe(k)}"
            found = _type_problem(inner, v, f"{name}.{k}")
            if found:
                return found
    return None


#: A decimal float literal (``1e-05``, ``5e-1``, ``1E3``, ``.5``): YAML 1.1 reads the forms
#: without a dot or without an exponent sign as strings; in a numeric field they are numbers.
_FLOAT_LITERAL = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")


def _as_number(value):
    """``value``, or the float it spells when it is a string holding a finite float literal."""
    if isinstance(value, str) and _FLOAT_LITERAL.fullmatch(value.strip()):
        number = float(value)
        if math.isfinite(number):
            return number
    return value


def _coerce_numbers(t, value):
    """``value`` with float literals read as strings turned into numbers where ``t`` is numeric."""
    t = _resolve(t)
    origin = getattr(t, "__origin__", None)
    if t is float:
        return _as_number(value)
    if origin is list and t.__args__ and _resolve(t.__args__[0]) is float:
        return [_as_number(v) for v in value] if isinstance(value, list) else value
    if origin is dict and isinstance(value, dict):
        return {k: _coerce_numbers(t.__args__[1], v) for k, v in value.items()}
    return value


def _coerce_tree(tree, schema) -> None:
    """:func:`_coerce_numbers` over a checked-keys tree, in place."""
    fields = {f.name: f for f in dataclasses.fields(schema)}
    for key, value in tree.items():
        t = _resolve(fields[key].type)
        if dataclasses.is_dataclass(t):
            if isinstance(value, dict):
                _coerce_tree(value, t)
        else:
            tree[key] = _coerce_numbers(t, value)


def _locate_type_problem(tree, schema, prefix: str):
    """The first (dotted name, message) whose value does not fit the schema, or None."""
    fields = {f.name: f for f in dataclasses.fields(schema)}
    for key, value in tree.items():
        t = _resolve(fields[key].type)
        name = f"{prefix}{key}"
        if dataclasses.is_dataclass(t):
            found = _locate_type_problem(value, t, f"{name}.")
        else:
            found = _type_problem(t, value, name)
        if found:
            return found
    return None


def _parse_override(item: str):
    """(dotted key, value) of one ``--set dotted.key=value``; the value is parsed as YAML."""
    if "=" not in item:
        raise ScenarioError(f"--set {item}: expected dotted.key=value")
    key, value = item.split("=", 1)
    key = key.strip()
    if not key:
        raise ScenarioError(f"--set {item}: empty key (expected dotted.key=value)")
    if any(not part.strip() for part in key.split(".")):
        raise ScenarioError(f"--set {item}: empty part in the key {key!r}")
    try:
        parsed = parse_yaml(value, f"--set {key}") if value.strip() else ""
    except ScenarioError:
        parsed = value  # not YAML: a plain string (type-checked below)
    return key, parsed


def load_scenario(path=None, *, text: str | None = None, overrides=()) -> Scenario:
    """Loads and validates a scenario.

    path: a YAML file (or None to start from the defaults, or with ``text``).
    overrides: ``"dotted.key=value"`` strings; the value is parsed as YAML.

    An empty file (or one holding only comments) is refused: it would run every
    default silently.
    """
    from pydrake.common.yaml import yaml_load_typed

    source = "the scenario"
    if path is not None:
        source = str(path)
        text = read_scenario_text(path)
    if text is None:
        tree = {}
    else:
        tree = parse_yaml(text, source)
        if tree is None:
            raise ScenarioError(
                f"scenario: {source} is empty (no settings); start from a file in diagrams/"
            )
    if not isinstance(tree, dict):
        raise ScenarioError(f"scenario: the top level must be a mapping, got {_describe(tree)}")
    if isinstance(overrides, (str, bytes, dict)) or not hasattr(overrides, "__iter__"):
        raise ScenarioError(
            "overrides: expected a list of 'dotted.key=value' strings, got "
            f"{type(overrides).__name__} {overrides!r:.60}"
        )
    for item in overrides:
        key, parsed = _parse_override(item)
        _set_dotted(tree, key, parsed)
    _check_keys(tree, Scenario, "")
    _coerce_tree(tree, Scenario)
    found = _locate_type_problem(tree, Scenario, "")
    if found:
        raise ScenarioError(f"{found[0]}: {found[1]}")
    try:
        scenario = yaml_load_typed(schema=Scenario, data=yaml.safe_dump(tree))
    except Exception as e:  # the typed loader's own complaint, on a value it still refuses
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ScenarioError(f"scenario: wrong type ({msg})") from None
    validate(scenario)
    return scenario


def dump_scenario(scenario: Scenario) -> str:
    """The resolved scenario as YAML (every field, defaults included)."""
    from pydrake.common.yaml import yaml_dump_typed

    return yaml_dump_typed(scenario)


def resolve_model_path(uri: str) -> Path:
    """Maps a ``package://projservo_models/...`` URI or a path to a file."""
    prefix = f"package://{PACKAGE_NAME}/"
    if uri.startswith(prefix):
        path = MODELS_DIR / uri[len(prefix) :]
    elif uri.startswith("package://"):
        raise ValueError(f"unknown package in {uri} (only {PACKAGE_NAME} is available offline)")
    else:
        path = Path(uri)
    if not path.is_file():
        raise FileNotFoundError(str(path))
    return path


def _check(cond: bool, name: str, message: str) -> None:
    if not cond:
        raise ScenarioError(f"{name}: {message}")


def _plain(v):
    """A numpy scalar or array as the Python value or list it holds; anything else as is."""
    if hasattr(v, "dtype") and hasattr(v, "tolist"):  # np.generic, np.ndarray
        return v.tolist()
    return v


def _check_types(obj, prefix: str = "") -> None:
    """Each field of the config dataclass ``obj`` has its annotated type (a Scenario changed in
    Python: ``dataclasses.replace``, attribute assignment); numpy scalars and arrays are
    replaced by the Python values they hold, tuples by lists. ScenarioError naming the field
    otherwise (the messages of a loaded file's type check, :func:`_type_problem`)."""
    for f in dataclasses.fields(obj):
        where = prefix + f.name
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(f.type):
            if not isinstance(v, f.type):
                raise ScenarioError(f"{where}: expected a section, got {type(v).__name__}")
            _check_types(v, where + ".")
            continue
        plain = _plain(v)
        if isinstance(plain, (list, tuple)):
            plain = [_plain(x) for x in plain]
        if plain is not v:
            setattr(obj, f.name, plain)
        found = _type_problem(f.type, plain, where)
        if found:
            raise ScenarioError(f"{found[0]}: {found[1]}")


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _in(x, lo, hi) -> bool:
    """Finite and in [lo, hi]."""
    return _finite(x) and lo <= x <= hi


def _vector(v, n: int, bound: float = math.inf) -> bool:
    return len(v) == n and all(_finite(x) and abs(x) <= bound for x in v)


#: Upper bounds that keep a scenario's cost and memory finite (documented in the README).
MAX_DURATION_S = 3600.0
MIN_PLANT_STEP_S = 1e-5
MAX_RATE_HZ = 1000.0
MAX_LATENCY_FRAMES = 100
MAX_IMAGE_PX = 16384
MAX_NOISE_PX = 100.0
MAX_TRIAL_ANGLES = 20
MIN_TRIAL_DEG = 1e-3  # a trial motion the identification can tell from none (1.7e-5 rad)
MAX_SEED = 2**63 - 1
MAX_MOVE_S = 60.0
MAX_POSITION_M = 1e4  # |coordinate| of a point or translation (squares stay far from overflow)
MAX_AXIS = 1e6  # |component| of a direction (normalized by its squared norm downstream)


_POINT = f"needs 3 finite numbers (m), |x| <= {MAX_POSITION_M:g}"


def _check_seed(seed, name: str) -> None:
    _check(0 <= seed <= MAX_SEED, name, f"must be an integer in [0, 2^63), got {seed}")


def validate(s: Scenario) -> None:
    """Range, size and file checks; raises ScenarioError naming the field.

    Every number is checked finite and in range here, before Drake sees it. Checks
    that need the models (frame names, the marker count, joint limits, what the rig
    sees) are made when the world is built (``world.py``, ``identify.py``).
    """
    from projservo_drake.rig import rig_geometry_problem

    if not isinstance(s, Scenario):
        raise ScenarioError(
            f"scenario: expected a Scenario (projservo_drake.load_scenario(path)), got "
            f"{type(s).__name__}"
        )
    _check_types(s)
    for name in ("arm", "tool", "camera_body"):
        uri = getattr(s.models, name)
        try:
            resolve_model_path(uri)
        except (FileNotFoundError, ValueError) as e:
            raise ScenarioError(f"models.{name}: model file not found: {e}") from None
    _check(s.models.face_markers >= 3, "models.face_markers", "needs at least 3")
    for name in ("arm_base", "arm_flange", "tool_body"):
        _check(bool(getattr(s.models, name).strip()), f"models.{name}", "must not be empty")
    r = s.rig
    _check(_vector(r.position, 3, MAX_POSITION_M), "rig.position", _POINT)
    _check(_vector(r.look_at, 3, MAX_POSITION_M), "rig.look_at", _POINT)
    _check(_in(r.baseline, 1e-3, 100.0), "rig.baseline", "must be in [0.001, 100] m")
    _check(_in(r.focal_px, 1.0, 1e6), "rig.focal_px", "must be in [1, 1e6] px")
    for name in ("width", "height"):
        _check(
            16 <= getattr(r, name) <= MAX_IMAGE_PX,
            f"rig.{name}",
            f"image must be between 16x16 and {MAX_IMAGE_PX}x{MAX_IMAGE_PX}",
        )
    problem = rig_geometry_problem(position=r.position, look_at=r.look_at, baseline=r.baseline)
    _check(problem is None, "rig.look_at", str(problem))
    se = s.sensor
    _check(
        se.kind in ("ideal", "rendered"),
        "sensor.kind",
        f"unknown sensor '{se.kind}' (known: ideal, rendered)",
    )
    _check(
        _finite(se.rate_hz) and 0 < se.rate_hz <= MAX_RATE_HZ,
        "sensor.rate_hz",
        f"must be in (0, {MAX_RATE_HZ:.0f}] Hz",
    )
    _check(
        0 <= se.latency_frames <= MAX_LATENCY_FRAMES,
        "sensor.latency_frames",
        f"must be in [0, {MAX_LATENCY_FRAMES}]",
    )
    _check(
        _in(se.noise_px, 0.0, MAX_NOISE_PX), "sensor.noise_px", f"must be in [0, {MAX_NOISE_PX}]"
    )
    _check_seed(se.seed, "sensor.seed")
    t = s.task
    _check(len(t.start_q_deg) == 6, "task.start_q_deg", "needs 6 joint angles (deg)")
    _check(all(map(_finite, t.start_q_deg)), "task.start_q_deg", "must be finite")
    g = t.goal
    _check(_in(g.angle_deg, -360.0, 360.0), "task.goal.angle_deg", "must be in [-360, 360] deg")
    _check(
        _vector(g.axis, 3, MAX_AXIS),
        "task.goal.axis",
        f"needs 3 finite numbers, |x| <= {MAX_AXIS:g}",
    )
    _check(
        abs(g.angle_deg) < 1e-12 or math.hypot(*g.axis) > 1e-9, "task.goal.axis", "must be nonzero"
    )
    _check(_vector(g.translation, 3, MAX_POSITION_M), "task.goal.translation", _POINT)
    _check(g.frame in ("rig", "world"), "task.goal.frame", "must be 'rig' or 'world'")
    _check(1 <= g.frames <= 1000, "task.goal.frames", "must be in [1, 1000]")
    i = s.identification
    _check(
        not i.model or Path(i.model).is_file(),
        "identification.model",
        f"model file not found: {i.model}",
    )
    _check(len(i.home_q_deg) in (0, 6), "identification.home_q_deg", "needs 0 or 6 angles")
    _check(all(map(_finite, i.home_q_deg)), "identification.home_q_deg", "must be finite")
    _check(
        1 <= len(i.trial_angles_deg) <= MAX_TRIAL_ANGLES
        and all(_finite(a) and MIN_TRIAL_DEG <= abs(a) < 90 for a in i.trial_angles_deg),
        "identification.trial_angles_deg",
        f"needs 1 to {MAX_TRIAL_ANGLES} angles with {MIN_TRIAL_DEG:g} <= |angle| < 90 deg",
    )
    _check(
        _finite(i.noise_px) and i.noise_px <= MAX_NOISE_PX,
        "identification.noise_px",
        f"must be <= {MAX_NOISE_PX} (negative: the sensor's noise)",
    )
    _check_seed(i.seed, "identification.seed")
    _check(
        _finite(i.move_s) and 0 < i.move_s <= MAX_MOVE_S,
        "identification.move_s",
        f"must be in (0, {MAX_MOVE_S:.0f}] s",
    )
    _check(
        _in(i.settle_s, 0.0, MAX_MOVE_S),
        "identification.settle_s",
        f"must be in [0, {MAX_MOVE_S:.0f}] s",
    )
    tr = s.trajectory
    _check(tr.profile in ("exponential", "linear"), "trajectory.profile", "exponential or linear")
    orders = ("simultaneous", "translation-first", "rotation-first", "planar-first")
    _check(tr.order in orders, "trajectory.order", f"one of {', '.join(orders)}")
    _check(_finite(tr.t_star_s) and tr.t_star_s > 0, "trajectory.t_star_s", "must be > 0")
    _check(
        _finite(tr.prediction_gate_px) and tr.prediction_gate_px >= 0,
        "trajectory.prediction_gate_px",
        "must be >= 0",
    )
    _check(
        _finite(tr.fused_visibility_margin) and 0.0 <= tr.fused_visibility_margin < 1.0,
        "trajectory.fused_visibility_margin",
        "must be in [0, 1)",
    )
    _check(
        -1 <= tr.centre_marker < s.models.face_markers,
        "trajectory.centre_marker",
        "a face marker index or -1",
    )
    c = s.controller
    validate_controller(c.name, c.gains)
    _check(
        _finite(c.joint_speed_limit_deg_s) and c.joint_speed_limit_deg_s >= 0,
        "controller.joint_speed_limit_deg_s",
        "must be >= 0",
    )
    _check(
        _finite(c.delay_s) and 0 <= c.delay_s < 1.0 / se.rate_hz,
        "controller.delay_s",
        f"must be in [0, {1.0 / se.rate_hz:g}) s, within one frame of sensor.rate_hz "
        f"{se.rate_hz:g} (default 0.001 s: set it lower for rates of 1000 Hz and above)",
    )
    _check(c.finish in FINISH_MODES, "controller.finish", f"one of {', '.join(FINISH_MODES)}")
    for key in ("finish_rotation_deg", "finish_image_px", "finish_ramp_s", "finish_gain"):
        v = getattr(c, key)
        _check(_finite(v) and v > 0, f"controller.{key}", "must be > 0")
    _check(
        _finite(c.finish_release) and c.finish_release > 1.0,
        "controller.finish_release",
        "must be > 1 (the hysteresis band)",
    )
    _check(
        tr.reconstruction in ("auto", *RECONSTRUCTIONS),
        "trajectory.reconstruction",
        f"one of auto, {', '.join(RECONSTRUCTIONS)}",
    )
    a = s.arm_interface
    _check(
        a.kind in ("dynamic", "kinematic"),
        "arm_interface.kind",
        f"unknown arm interface '{a.kind}' (known: dynamic, kinematic)",
    )
    _check(_in(a.kp, 1e-9, 1e9), "arm_interface.kp", "must be in (0, 1e9]")
    _check(_in(a.kd, 0.0, 1e9), "arm_interface.kd", "must be in [0, 1e9]")
    _check(_in(a.ki, 0.0, 1e9), "arm_interface.ki", "must be in [0, 1e9]")
    cv = s.convergence
    _check(
        _finite(cv.image_tol_px) and cv.image_tol_px > 0, "convergence.image_tol_px", "must be > 0"
    )
    _check(
        _finite(cv.marker_tol_mm) and cv.marker_tol_mm > 0,
        "convergence.marker_tol_mm",
        "must be > 0",
    )
    _check(_in(cv.hold_s, 0.0, MAX_DURATION_S), "convergence.hold_s", "must be finite and >= 0")
    fa = s.faults
    _check(_finite(fa.drop_prob) and 0 <= fa.drop_prob < 1, "faults.drop_prob", "must be in [0, 1)")
    _check(_in(fa.outlier_prob, 0.0, 1.0), "faults.outlier_prob", "must be in [0, 1]")
    _check_seed(fa.seed, "faults.seed")
    _check(fa.bump_camera in (1, 2), "faults.bump_camera", "must be 1 or 2")
    _check(
        _vector(fa.bump_translation_m, 3, MAX_POSITION_M),
        "faults.bump_translation_m",
        _POINT,
    )
    _check(
        _vector(fa.bump_rotation_deg, 3, 360.0),
        "faults.bump_rotation_deg",
        "needs 3 finite angles in [-360, 360] deg",
    )
    _check(_in(fa.joint_lag_s, 0.0, 10.0), "faults.joint_lag_s", "must be in [0, 10] s")
    # A lag the plant step cannot resolve: the error-controlled integrator of its continuous
    # state then takes steps of about the lag (a 1e-9 s lag ran for minutes per second).
    _check(
        fa.joint_lag_s == 0.0 or not _finite(s.plant_step_s) or fa.joint_lag_s >= s.plant_step_s,
        "faults.joint_lag_s",
        f"must be 0 or at least the plant step (plant_step_s = {s.plant_step_s:g} s)",
    )
    _check(
        _finite(s.duration_s) and 0 < s.duration_s <= MAX_DURATION_S,
        "duration_s",
        f"must be in (0, {MAX_DURATION_S:.0f}] s",
    )
    _check(
        _in(s.plant_step_s, MIN_PLANT_STEP_S, 0.01),
        "plant_step_s",
        f"must be in [{MIN_PLANT_STEP_S:g}, 0.01] s",
    )
    _check(s.plant_step_s < 1.0 / se.rate_hz, "plant_step_s", "must be shorter than a sensor frame")
    _check(isinstance(s.extend, list), "extend", "expected a list of package.module:function")
    from projservo_drake.extensions import load_extensions

    load_extensions(s.extend)  # importable callbacks of (builder, loop), each named extend[i]


def reconstruction_of(s: Scenario) -> str:
    """The estimator of the current and target points, ``trajectory.reconstruction`` with
    ``auto`` resolved: ``structure`` with a finishing stage, ``triangulation`` without."""
    r = s.trajectory.reconstruction
    if r == "auto":
        return "triangulation" if s.controller.finish == "none" else "structure"
    return r


def replace(s: Scenario, **changes) -> Scenario:
    """A copy with top-level fields replaced (dataclasses.replace, re-validated)."""
    out = dataclasses.replace(s, **changes)
    validate(out)
    return out


def _field_comments(cls) -> dict[str, str]:
    """The ``# comment`` lines right above each field of a config dataclass."""
    import inspect

    out, pending = {}, []
    try:
        lines = inspect.getsource(cls).splitlines()[1:]
    except (OSError, TypeError):
        return out
    for line in lines:
        text = line.strip()
        if text.startswith("#"):
            pending.append(text.lstrip("#").strip())
            continue
        name, colon, _ = text.partition(":")
        if colon and name.isidentifier() and pending:
            out[name] = " ".join(pending)
        pending = []
    return out


def _probe_range(path: str, value, scenario: Scenario) -> str:
    """The validator's own words for the values ``path`` accepts (its message for ``value``)."""
    import copy

    s = copy.deepcopy(scenario)
    *parents, leaf = path.split(".")
    node = s
    for p in parents:
        node = getattr(node, p)
    setattr(node, leaf, value)
    try:
        validate(s)
    except ScenarioError as e:
        text = str(e)
        if text.startswith(path + ":"):
            text = text[len(path) + 1 :].strip().split(", got ")[0]
            if "(known: " in text:
                return "one of " + text.split("(known: ", 1)[1].split(")")[0]
            if str(value) in text or "not found" in text:
                return ""  # the probe echoed, not a statement of the accepted values
            return text
    except Exception:
        return ""
    return ""


def describe_schema() -> str:
    """Every scenario field with its default, its documentation and its accepted range.

    The ranges are the validator's own messages (each field set to a value it must
    refuse), so they cannot drift from :func:`validate`. YAML with comments; what
    ``projservo scenario --defaults`` prints.
    """
    import textwrap
    import typing

    base = Scenario()
    lines = [
        "# Every scenario field: default value, meaning (# above) and accepted values",
        "# (# after; from the validator). Unknown keys are refused.",
    ]

    def probes(t, default):
        if t is float:
            return [float("nan"), -1e12, 1e12]
        if t is int:
            return [-(10**12), 10**12]
        if t is str:
            return ["?not-a-value?"]
        if typing.get_origin(t) is list:
            return [[float("nan")] * max(1, len(default))]
        return []

    def walk(obj, prefix: str, indent: int):
        comments = _field_comments(type(obj))
        hints = typing.get_type_hints(type(obj))
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            path = f"{prefix}{f.name}"
            pad = "  " * indent
            if f.name in comments:
                for part in textwrap.wrap(comments[f.name], 96 - len(pad)):
                    lines.append(f"{pad}# {part}")
            if dataclasses.is_dataclass(value):
                lines.append(f"{pad}{f.name}:")
                walk(value, path + ".", indent + 1)
                continue
            rng = ""
            for probe in probes(hints[f.name], value):
                rng = _probe_range(path, probe, base)
                if rng:
                    break
            shown = yaml.safe_dump(value, default_flow_style=True).strip()
            if shown.endswith("\n..."):
                shown = shown[:-4].strip()
            shown = shown.removesuffix("...").strip()
            lines.append(f"{pad}{f.name}: {shown}" + (f"  # {rng}" if rng else ""))

    walk(base, "", 0)
    return "\n".join(lines) + "\n"
