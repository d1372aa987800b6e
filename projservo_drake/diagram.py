"""Assembles the closed-loop Diagram from a scenario, Drake style: parts and one builder.

::

    plant --body_poses--> sensor --observations--> controller --qdot--> arm interface
      ^                                ^   goal (constant) ^                  |
      |                                +---- q <-----------+                  v
      +---- InverseDynamicsController <---- desired state [q_d, qdot] <-------+

    monitor <- body_poses, state, qdot, controller status   (ground truth only)

:func:`build_closed_loop` adds the parts to one DiagramBuilder with the
``add_*`` functions below, which a user may also call to wire a loop of their
own (another sensor, an extra filter): each takes the builder and returns the
system it added. Two extension points: ``controller=`` (a law name, an import
path, a block class or a factory) and ``extend=`` (a callback that receives the
builder and the parts before the diagram is built: it may add systems, loggers,
or ``builder.Disconnect`` a connection and insert its own system).

The projective model is never identified here: pass it (``projective_model=``),
e.g. from :func:`projservo_drake.identify.projective_model_for`, when the law
needs it. The built diagram's default context is the scenario's start (the
plant's default positions and the velocity interface both start at
``task.start_q_deg``), so ``Simulator(loop.diagram)`` is right as it is.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Demultiplexer, LogVectorOutput

from projservo_drake import laws
from projservo_drake.control.finish import FinishSchedule
from projservo_drake.errors import ScenarioError
from projservo_drake.observations import pack_observation, unpack_observation
from projservo_drake.projective.structure_fit import MarkerStructure
from projservo_drake.rig import MarkerProjection
from projservo_drake.scenario import Scenario, reconstruction_of, validate
from projservo_drake.systems.arm import ArmPorts, add_arm_interface
from projservo_drake.systems.controllers import ControllerSetup, make_controller
from projservo_drake.systems.faults import add_frame_faults
from projservo_drake.systems.generator import TrajectoryGenerator
from projservo_drake.systems.monitor import GroundTruthMonitor
from projservo_drake.systems.reconstruction import (
    ProjectiveReconstruction,
    reconstruct,
    reconstruct_structure,
)
from projservo_drake.systems.sensors import IdealStereoSensor, capture, markers_seen
from projservo_drake.world import World, build_world, cameras_of, solve_goal_configuration


@dataclass
class ClosedLoop:
    """The built diagram and handles to its parts.

    Before :meth:`DiagramBuilder.Build` (in an ``extend`` callback) ``diagram``
    is None and ``builder`` the builder; afterwards the reverse.
    """

    diagram: Diagram
    world: World
    sensor: object
    controller: object
    monitor: object
    arm: ArmPorts
    monitor_log: object
    observation_log: object
    q_start: np.ndarray
    q_goal: np.ndarray
    X_WT_start: np.ndarray
    X_WT_goal: np.ndarray
    goal_observation: np.ndarray
    scenario: Scenario = None
    projective_model: object = None
    visualizer: object = None
    reconstruction: object = None
    generator: object = None
    guidance_log: object = None
    goal_source: object = None
    joint_positions: object = None
    builder: DiagramBuilder = None

    @property
    def integrator(self):
        """The velocity interface's integrator (its state is ``q_d - q_start``)."""
        return self.arm.integrator

    @property
    def law_name(self) -> str:
        return getattr(self.controller, "law_name", "") or self.scenario.controller.name


def insert_after(builder: DiagramBuilder, output, system, *, input_index: int = 0,
                 output_index: int = 0):  # fmt: skip
    """Puts ``system`` between the output port ``output`` and every input it feeds.

    For an ``extend`` callback: ``insert_after(builder, loop.sensor.GetOutputPort(
    "observations"), MySensorModel(...))`` makes each consumer of the sensor (the
    reconstruction, the controller, the observation log) read the system's output
    ``output_index`` instead, and feeds ``output`` to its input ``input_index``. Returns the
    system (added to the builder if it is not yet). ScenarioError when the sizes differ.
    """
    src_sys, src_index = output.get_system(), output.get_index()
    targets = [
        (dst_sys, dst_index)
        for (dst_sys, dst_index), (s, i) in builder.connection_map().items()
        if s is src_sys and i == src_index
    ]
    inp, out = system.get_input_port(input_index), system.get_output_port(output_index)
    for port, what in ((inp, "input"), (out, "output")):
        if port.size() != output.size():
            raise ScenarioError(
                f"extend: {system.get_name()}'s {what} {port.get_name()} has size "
                f"{port.size()}, {src_sys.get_name()}.{output.get_name()} has {output.size()}"
            )
    if system not in builder.GetSystems():
        builder.AddSystem(system)
    for dst_sys, dst_index in targets:
        dst = dst_sys.get_input_port(int(dst_index))
        builder.Disconnect(output, dst)
        builder.Connect(out, dst)
    builder.Connect(output, inp)
    return system


def goal_images(scenario: Scenario, world: World, X_WT_goal, q_goal=None) -> np.ndarray:
    """The goal stereo observation: the mean of ``goal.frames`` captures at the goal.

    The goal is shown to the rig as images (the arm, or a teacher, holds the
    tool at the goal); averaging a few static frames is what a user would do
    and keeps the target's pixel noise at ``noise_px / sqrt(frames)``.
    """
    if scenario.sensor.kind == "rendered" and q_goal is not None:
        return rendered_goal_images(scenario, q_goal)
    s = scenario.sensor
    g = scenario.task.goal
    noise = s.noise_px if g.noisy_goal_images else 0.0
    rng = np.random.default_rng([s.seed, 2**31 - 1])
    frames = [capture(world.cameras, X_WT_goal, world.tool, noise, rng) for _ in range(g.frames)]
    uv1 = np.mean([f[0][0] for f in frames], axis=0)
    uv2 = np.mean([f[1][0] for f in frames], axis=0)
    v1 = np.all([f[0][1] for f in frames], axis=0)
    v2 = np.all([f[1][1] for f in frames], axis=0)
    return pack_observation(uv1, uv2, v1, v2, 0.0)


def task_observations(scenario: Scenario, *, seed=0):
    """The task's first frame and goal images, outside any simulation.

    Returns (world, q_start, q_goal, start observation, goal observation), the
    observations as StereoObservation; the start frame carries the sensor's
    noise (drawn with ``seed``). For benchmarks and offline figures.
    """
    world = build_world(DiagramBuilder(), scenario, with_rig=False)
    q = np.radians(scenario.task.start_q_deg)
    q_goal, X_goal = solve_goal_configuration(scenario, q)
    check_goal_seen(world, X_goal)
    ctx = world.plant.CreateDefaultContext()
    world.plant.SetPositions(ctx, q)
    X_start = world.plant.EvalBodyPoseInWorld(ctx, world.tool_body).GetAsMatrix4()
    rng = np.random.default_rng(seed)
    (u1, v1), (u2, v2) = capture(world.cameras, X_start, world.tool, scenario.sensor.noise_px, rng)
    N = world.tool.n_markers
    start = unpack_observation(pack_observation(u1, u2, v1, v2, 0.0), N)
    goal = unpack_observation(goal_images(scenario, world, X_goal, q_goal), N)
    return world, q, q_goal, start, goal


def rendered_goal_images(scenario: Scenario, q_goal) -> np.ndarray:
    """Goal images of the rendered sensor: the goal pose rendered, markers detected.

    The same cameras, engine and detector as the loop's, so the target and the
    current observations carry the same detection bias.
    """
    from projservo_drake.systems.rendered import OfflineStereoRenderer

    return OfflineStereoRenderer(scenario).observe(q_goal)


def add_stereo_sensor(
    builder,
    world: World,
    scenario: Scenario,
    body_poses,
    *,
    save_images=None,
    projection=None,
    tool_pose=None,
):
    """The scenario's stereo sensor (ideal or rendered) and, when ``faults`` asks for
    dropped frames or outliers, the fault block after it.

    Returns the system whose ``observations`` output the consumers read: the sensor
    (named ``stereo_sensor``), or the :class:`~projservo_drake.systems.faults.FrameFaults`
    fed by it (``sensor_faults``). body_poses: the output port of the arm's body poses
    (the ideal sensor reads them; the rendered cameras read the scene graph instead);
    tool_pose: the arm's ``tool_pose`` output (:class:`~projservo_drake.systems.arm.ArmPorts`)
    or None: when given, the ideal sensor's ``tool_pose`` input is connected to it instead.
    projection: the ideal sensor's :class:`~projservo_drake.rig.MarkerProjection` of
    ``world.cameras`` (shared with the monitor), else its own.
    """
    s = scenario.sensor
    if s.kind == "rendered":
        from projservo_drake.systems.rendered import add_rendered_sensor

        sensor = add_rendered_sensor(builder, world, scenario, save_images=save_images)
    else:
        if save_images is not None:
            raise ScenarioError(
                "sensor.kind: --save-images needs a rendered sensor (kind: rendered)"
            )
        sensor = builder.AddSystem(
            IdealStereoSensor(
                cameras=world.cameras,
                tool=world.tool,
                tool_body_index=world.tool_body.index(),
                rate_hz=s.rate_hz,
                latency_frames=s.latency_frames,
                noise_px=s.noise_px,
                seed=s.seed,
                projection=projection,
            )
        )
        sensor.set_name("stereo_sensor")
        if tool_pose is not None:
            builder.Connect(tool_pose, sensor.GetInputPort("tool_pose"))
        else:
            builder.Connect(body_poses, sensor.GetInputPort("body_poses"))
    f = scenario.faults
    if f.drop_prob == 0 and f.outlier_prob == 0:
        return sensor
    return add_frame_faults(
        builder,
        sensor.GetOutputPort("observations"),
        n_markers=world.tool.n_markers,
        cameras=world.cameras,
        rate_hz=s.rate_hz,
        faults=f,
    )


def controller_setup(scenario: Scenario, world: World, projective_model=None) -> ControllerSetup:
    """What a controller block of this scenario is constructed with."""
    return ControllerSetup(
        n_markers=world.tool.n_markers,
        rate_hz=scenario.sensor.rate_hz,
        q_lower=world.q_lower,
        q_upper=world.q_upper,
        v_limit=world.v_limit,
        on_face=world.tool.on_face,
        # The calibration, done before any faults.rig bump.
        cameras=cameras_of(scenario, bumped=False)[:2],
        models=scenario.models,
        projective_model=projective_model,
        scenario=scenario,
        n_joints=world.plant.num_positions(),
    )


def controller_needs_model(controller) -> bool:
    """Whether a law (name, import path or class) needs the identified projective model."""
    cls = laws.load_class(controller) if isinstance(controller, str) else controller
    return bool(getattr(cls, "needs_projective_model", False))


def add_controller(builder, scenario: Scenario, world: World, *, controller=None, setup=None):
    """The controller block (a law name, import path, class or factory); returns it.

    controller: None (the scenario's ``controller.name``), a name or
    ``module:Class`` path, a block class, or a callable ``factory(setup, config)``
    returning a System with the block's ports. The system is named after the law.
    """
    setup = setup or controller_setup(scenario, world)
    config = scenario.controller
    if controller is None:
        controller = config.name
    if isinstance(controller, str) or isinstance(controller, type):
        block = make_controller(controller, setup=setup, config=config)
    elif callable(controller):
        from projservo_drake.systems.controllers import LeafSystemController, check_ports

        system = controller(setup, config)
        from pydrake.systems.framework import System

        if not isinstance(system, System):
            raise ScenarioError(
                f"controller: the factory {getattr(controller, '__qualname__', controller)!r} "
                f"returned {type(system).__name__}, not a Drake System"
            )
        if getattr(system, "law_name", None) is None and not system.HasOutputPort("status"):
            system = LeafSystemController(system, setup=setup, config=config)
        check_ports(system, type(system).__qualname__, n=setup.n_joints, n_markers=setup.n_markers)
        block = system
    else:
        raise ScenarioError(f"controller: expected a law name, class or factory: {controller!r}")
    name = getattr(block, "law_name", "") or config.name
    block.set_name(name.replace(":", "."))
    if getattr(block, "needs_projective_model", False) and setup.projective_model is None:
        raise ScenarioError(
            f"controller.name: {name} needs the identified projective model: pass "
            "projective_model=projective_model_for(scenario)[0] (projservo_drake.identify)"
        )
    return builder.AddSystem(block)


def check_controllers(scenario: Scenario, controllers, projective_model=None) -> None:
    """Builds each law's block once, outside any diagram: a broken plugin (import error,
    wrong constructor, missing ports) fails here with a ScenarioError, before any run."""
    world = build_world(DiagramBuilder(), scenario, with_rig=False)
    setup = controller_setup(scenario, world, projective_model)
    for law in controllers:
        add_controller(DiagramBuilder(), scenario, world, controller=law, setup=setup)


def finish_schedule(scenario: Scenario):
    """The direct laws' finishing stage of ``scenario.controller`` (None for ``finish: none``)."""
    c = scenario.controller
    if c.finish == "none":
        return None
    return FinishSchedule(
        rotation_deg=c.finish_rotation_deg,
        image_px=c.finish_image_px,
        release=c.finish_release,
        ramp_s=c.finish_ramp_s,
    )


def marker_structure(scenario: Scenario, model):
    """The model's MarkerStructure when ``trajectory.reconstruction`` resolves to structure."""
    if model is None or reconstruction_of(scenario) != "structure":
        return None
    return MarkerStructure.from_model(model)


def target_points(scenario: Scenario, model, goal) -> np.ndarray:
    """The direct laws' target: packed points (5 N + 1,) of the goal observation ``goal``.

    With ``trajectory.reconstruction`` structure, the marker structure fitted to both goal
    images (weights from ``sensor.noise_px`` over the square root of ``task.goal.frames``);
    with triangulation, every marker triangulated alone. The outlier gates scale with that
    noise (:func:`~projservo_drake.projective.stereo.noise_gate_px`).
    """
    structure = marker_structure(scenario, model)
    g = scenario.task.goal
    noise = (scenario.sensor.noise_px if g.noisy_goal_images else 0.0) / np.sqrt(g.frames)
    if structure is None:
        return reconstruct(model.stereo, goal, noise_px=noise)
    return reconstruct_structure(structure, model.stereo, goal, noise)


def add_reconstruction(builder, scenario: Scenario, world: World, model, observations):
    """ProjectiveReconstruction of the observations with the model's cameras: the marker
    structure fitted to both images, or every marker triangulated alone
    (``trajectory.reconstruction``). Returns the block."""
    reconstruction = builder.AddSystem(
        ProjectiveReconstruction(
            stereo=model.stereo,
            n_markers=world.tool.n_markers,
            structure=marker_structure(scenario, model),
            noise_px=scenario.sensor.noise_px,
        )
    )
    reconstruction.set_name("projective_reconstruction")
    builder.Connect(observations, reconstruction.get_input_port(0))
    return reconstruction


def add_generator(
    builder, scenario: Scenario, world: World, model, points, joint_positions, goal, *, finish=None
):
    """TrajectoryGenerator of the paper's partition (with its goal's target points).

    points: the reconstruction's ``points`` output; joint_positions: the measured
    joints (n); goal: the goal observation vector; finish: the finishing stage's
    FinishSchedule (:func:`finish_schedule`) for a block that blends it, else None.
    Returns (generator, target source).
    """
    generator = builder.AddSystem(
        TrajectoryGenerator(
            model=model,
            on_face=world.tool.on_face,
            config=scenario.trajectory,
            rate_hz=scenario.sensor.rate_hz,
            offset_s=scenario.controller.delay_s,
            finish=finish,
        )
    )
    generator.set_name("trajectory_generator")
    N = world.tool.n_markers
    target = builder.AddSystem(
        ConstantVectorSource(target_points(scenario, model, unpack_observation(goal, N)))
    )
    target.set_name("target_points")
    builder.Connect(points, generator.GetInputPort("points"))
    builder.Connect(target.get_output_port(), generator.GetInputPort("target_points"))
    builder.Connect(joint_positions, generator.GetInputPort("joint_positions"))
    return generator, target


def add_monitor(
    builder,
    scenario: Scenario,
    world: World,
    arm: ArmPorts,
    X_WT_start,
    X_WT_goal,
    *,
    projection=None,
):
    """The ground-truth monitor (metrics only; it never feeds the loop).

    projection: a :class:`~projservo_drake.rig.MarkerProjection` of ``world.cameras`` to
    share with the ideal sensor (one projection of the markers a frame), else its own. The
    monitor reads ``arm.tool_pose`` when the arm gives it, else ``arm.body_poses``.
    """
    cv = scenario.convergence
    monitor = builder.AddSystem(
        GroundTruthMonitor(
            cameras=world.cameras,
            tool=world.tool,
            tool_body_index=world.tool_body.index(),
            X_WT_start=X_WT_start,
            X_WT_goal=X_WT_goal,
            period=1.0 / scenario.sensor.rate_hz,
            image_tol_px=cv.image_tol_px,
            marker_tol_m=cv.marker_tol_mm * 1e-3,
            hold_s=cv.hold_s,
            stop_when_converged=cv.stop_when_converged,
            projection=projection,
        )
    )
    monitor.set_name("ground_truth_monitor")
    if arm.tool_pose is not None:
        builder.Connect(arm.tool_pose, monitor.GetInputPort("tool_pose"))
    else:
        builder.Connect(arm.body_poses, monitor.GetInputPort("body_poses"))
    builder.Connect(arm.state, monitor.GetInputPort("state"))
    return monitor


def check_goal_seen(world: World, X_WT_goal) -> None:
    """Raises a ScenarioError (``task.goal: ...``) unless both cameras see every marker at the
    goal pose X_WT_goal (4, 4): inside the image, in front of the camera, the face turned
    towards it (:func:`~projservo_drake.systems.sensors.markers_seen`, the sweep's task filter
    without its margins). The goal is given as images: a marker they miss has no target, and
    the laws would stop at once with ``markers_missing``.
    """
    N = world.tool.n_markers
    names = ("camera 1 (left)", "camera 2 (right)")
    missed = [
        f"{name} does not see {N - int(np.count_nonzero(seen))} of the {N} markers"
        for name, seen in zip(names, markers_seen(world.cameras, X_WT_goal, world.tool))
        if not seen.all()
    ]
    if missed:
        raise ScenarioError(
            f"task.goal: at the goal pose {', '.join(missed)} (outside the image, behind the "
            "camera, or on the face turned away): the goal images must show every marker to "
            "both cameras"
        )


def start_and_goal(scenario: Scenario, world: World):
    """(q_start, q_goal, X_WT_start, X_WT_goal) of the task (Drake IK for the goal).

    Raises ScenarioError (``task.goal: ...``) when the goal is unreachable or when its markers
    are not all seen by both cameras (:func:`check_goal_seen`).
    """
    plant = world.plant
    q_start = np.radians(scenario.task.start_q_deg)
    q_goal, X_WT_goal = solve_goal_configuration(scenario, q_start)
    check_goal_seen(world, X_WT_goal)
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, q_start)
    X_WT_start = plant.EvalBodyPoseInWorld(ctx, world.tool_body).GetAsMatrix4()
    return q_start, q_goal, X_WT_start, X_WT_goal


def build_closed_loop(
    scenario: Scenario,
    *,
    controller=None,
    projective_model=None,
    extend=None,
    meshcat=None,
    save_images=None,
) -> ClosedLoop:
    """Builds the closed loop of ``scenario`` (raises ScenarioError on bad input).

    controller: see :func:`add_controller` (default: the scenario's law).
    projective_model: the identified model, required by the projective laws
    (``needs_projective_model``); also gives the loop its reconstruction block.
    extend: ``callback(builder, loop)`` called before the diagram is built, with
    ``loop`` the :class:`ClosedLoop` so far (handles to every part); after the scenario's own
    ``extend`` list (projservo_drake/extensions.py), which every process of a sweep applies.
    meshcat: a ``pydrake.geometry.Meshcat`` for a live view (publishing at 30 Hz).
    save_images: a folder for the rendered sensor's frames (PNG).
    """
    validate(scenario)  # a Scenario changed in Python is checked as a loaded one is
    builder = DiagramBuilder()
    world = build_world(builder, scenario, kinematic=scenario.arm_interface.kind == "kinematic")
    n = world.plant.num_positions()
    q_start, q_goal, X_WT_start, X_WT_goal = start_and_goal(scenario, world)

    setup = controller_setup(scenario, world, projective_model)
    block = add_controller(builder, scenario, world, controller=controller, setup=setup)
    arm = add_arm_interface(builder, world, scenario, q_start=q_start)
    # The markers' true projection, computed once for the sensor and the monitor at a pose.
    projection = MarkerProjection(world.cameras, world.tool.p_TM)
    sensor = add_stereo_sensor(
        builder,
        world,
        scenario,
        arm.body_poses,
        save_images=save_images,
        projection=projection,
        tool_pose=arm.tool_pose,
    )
    observations = sensor.GetOutputPort("observations")

    reconstruction = None
    if projective_model is not None:
        reconstruction = add_reconstruction(
            builder, scenario, world, projective_model, observations
        )

    goal_obs = goal_images(scenario, world, X_WT_goal, q_goal)
    goal_src = builder.AddSystem(ConstantVectorSource(goal_obs))
    goal_src.set_name("goal_images")

    demux = builder.AddSystem(Demultiplexer([n, n]))
    demux.set_name("joint_positions")
    builder.Connect(arm.state, demux.get_input_port(0))
    q_port = demux.get_output_port(0)

    rate = scenario.sensor.rate_hz
    generator = guidance_log = None
    if getattr(block, "needs_generator", False) and projective_model is None:
        raise ScenarioError(
            f"controller.name: {getattr(block, 'law_name', '') or scenario.controller.name} "
            "sets needs_generator, which "
            "needs the identified projective model: set needs_projective_model = True too "
            "(or pass projective_model=)"
        )
    if getattr(block, "needs_generator", False):
        generator, _ = add_generator(
            builder,
            scenario,
            world,
            projective_model,
            reconstruction.get_output_port(0),
            q_port,
            goal_obs,
            finish=finish_schedule(scenario) if getattr(block, "finishes", False) else None,
        )
        builder.Connect(generator.GetOutputPort("guidance_object"), block.GetInputPort("guidance"))
        guidance_log = LogVectorOutput(generator.GetOutputPort("guidance"), builder, 1.0 / rate)
        guidance_log.set_name("guidance_log")
    builder.Connect(observations, block.GetInputPort("observations"))
    builder.Connect(goal_src.get_output_port(), block.GetInputPort("goal_observations"))
    builder.Connect(q_port, block.GetInputPort("joint_positions"))
    qdot = block.GetOutputPort("joint_velocity_command")
    builder.Connect(qdot, arm.command)

    monitor = add_monitor(
        builder, scenario, world, arm, X_WT_start, X_WT_goal, projection=projection
    )
    builder.Connect(qdot, monitor.GetInputPort("command"))
    builder.Connect(block.GetOutputPort("status"), monitor.GetInputPort("controller_status"))
    monitor_log = LogVectorOutput(monitor.get_output_port(0), builder, 1.0 / rate)
    monitor_log.set_name("monitor_log")
    observation_log = LogVectorOutput(observations, builder, 1.0 / rate)
    observation_log.set_name("observation_log")

    visualizer = None
    if meshcat is not None:
        from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams

        visualizer = MeshcatVisualizer.AddToBuilder(
            builder, world.scene_graph, meshcat, MeshcatVisualizerParams(publish_period=1 / 30)
        )
    loop = ClosedLoop(
        diagram=None,
        world=world,
        sensor=sensor,
        controller=block,
        monitor=monitor,
        arm=arm,
        monitor_log=monitor_log,
        observation_log=observation_log,
        q_start=q_start,
        q_goal=q_goal,
        X_WT_start=X_WT_start,
        X_WT_goal=X_WT_goal,
        goal_observation=goal_obs,
        scenario=scenario,
        projective_model=projective_model,
        visualizer=visualizer,
        reconstruction=reconstruction,
        generator=generator,
        guidance_log=guidance_log,
        goal_source=goal_src,
        joint_positions=q_port,
        builder=builder,
    )
    if scenario.extend:
        from projservo_drake.extensions import apply_extensions

        apply_extensions(scenario.extend, builder, loop)
    if extend is not None:
        from projservo_drake.extensions import call_extension, check_callback

        label = getattr(extend, "__qualname__", type(extend).__name__)
        check_callback(extend, "extend", label)
        call_extension(extend, builder, loop, "extend", label)
    loop.diagram = builder.Build()
    loop.diagram.set_name(f"projservo_{scenario.name}")
    loop.builder = None
    return loop
