"""Assembles the closed-loop Diagram from a scenario.

::

    plant --body_poses--> sensor --observations--> controller --qdot--> integrator
      ^                                ^   goal (constant) ^                  |
      |                                +---- q <-----------+                  v
      +---- InverseDynamicsController <---- desired state [q_d, qdot] <-------+

    monitor <- body_poses, state, qdot, controller status   (ground truth only)

The joint-velocity interface integrates the (zero-order-held) command at the
plant step into a desired state tracked by Drake's InverseDynamicsController
(gravity compensated). Loggers record the monitor's samples and the
observations at the sensor rate.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    ConstantVectorSource,
    Demultiplexer,
    DiscreteTimeIntegrator,
    FirstOrderLowPassFilter,
    LogVectorOutput,
    Multiplexer,
)

from projservo_drake.errors import ScenarioError
from projservo_drake.observations import pack_observation, unpack_observation
from projservo_drake.scenario import Scenario
from projservo_drake.systems.controllers import CONTROLLERS, ControllerSetup, make_controller
from projservo_drake.systems.generator import TrajectoryGenerator
from projservo_drake.systems.monitor import GroundTruthMonitor
from projservo_drake.systems.reconstruction import ProjectiveReconstruction, reconstruct
from projservo_drake.systems.sensors import IdealStereoSensor, capture
from projservo_drake.world import World, build_world, cameras_of, solve_goal_configuration


@dataclass
class ClosedLoop:
    """The built diagram and handles to its parts."""

    diagram: Diagram
    world: World
    sensor: object
    controller: object
    monitor: object
    integrator: object
    monitor_log: object
    observation_log: object
    q_start: np.ndarray
    q_goal: np.ndarray
    X_WT_start: np.ndarray
    X_WT_goal: np.ndarray
    goal_observation: np.ndarray
    visualizer: object = None
    reconstruction: object = None
    generator: object = None
    guidance_log: object = None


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
    (uv1, v1), (uv2, v2) = frames[0]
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


def add_velocity_interface(builder, world: World, scenario: Scenario, command_port):
    """Joint-velocity interface: command -> integrated desired state -> plant.

    The command (n, rad/s) is integrated at the plant step into ``q_d``; the
    desired state ``[q_d, qdot]`` is tracked by an InverseDynamicsController
    on the arm model (gravity and inertia compensated, PD gains of
    ``scenario.arm_interface``). Returns the integrator (its state is q_d).
    With ``faults.joint_lag_s`` > 0 the command first passes a first-order lag
    (the joints track the commanded velocity with that time constant).
    """
    plant = world.plant
    n = plant.num_positions()
    lag_s = scenario.faults.joint_lag_s
    if lag_s > 0:
        lag = builder.AddSystem(FirstOrderLowPassFilter(lag_s, n))
        lag.set_name("joint_velocity_lag")
        builder.Connect(command_port, lag.get_input_port(0))
        command_port = lag.get_output_port(0)
    integrator = builder.AddSystem(DiscreteTimeIntegrator(n, scenario.plant_step_s))
    integrator.set_name("velocity_integrator")
    desired = builder.AddSystem(Multiplexer([n, n]))
    desired.set_name("desired_state")
    builder.Connect(command_port, integrator.get_input_port(0))
    builder.Connect(integrator.get_output_port(0), desired.get_input_port(0))
    builder.Connect(command_port, desired.get_input_port(1))
    add_joint_tracking(builder, world, scenario, desired.get_output_port(0))
    return integrator


def add_joint_tracking(builder, world: World, scenario: Scenario, desired_state_port):
    """InverseDynamicsController of the arm tracking ``desired_state_port`` ([q, v]).

    Gravity and inertia compensated; PD gains of ``scenario.arm_interface``.
    Returns the controller.
    """
    plant = world.plant
    n = plant.num_positions()
    a = scenario.arm_interface
    idc = builder.AddSystem(
        InverseDynamicsController(
            plant,
            kp=np.full(n, a.kp),
            ki=np.full(n, a.ki),
            kd=np.full(n, a.kd),
            has_reference_acceleration=False,
        )
    )
    idc.set_name("inverse_dynamics")
    builder.Connect(desired_state_port, idc.get_input_port_desired_state())
    builder.Connect(plant.get_state_output_port(world.arm), idc.get_input_port_estimated_state())
    builder.Connect(idc.get_output_port_control(), plant.get_actuation_input_port(world.arm))
    return idc


def build_closed_loop(
    scenario: Scenario, *, meshcat=None, projective_model=None, save_images=None
) -> ClosedLoop:
    """Builds the closed loop of ``scenario`` (raises ScenarioError on bad input)."""
    builder = DiagramBuilder()
    world = build_world(builder, scenario)
    plant = world.plant
    n = plant.num_positions()
    q_start = np.radians(scenario.task.start_q_deg)
    q_goal, X_WT_goal = solve_goal_configuration(scenario, q_start)
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, q_start)
    X_WT_start = plant.EvalBodyPoseInWorld(ctx, world.tool_body).GetAsMatrix4()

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
                drop_prob=scenario.faults.drop_prob,
                outlier_prob=scenario.faults.outlier_prob,
                fault_seed=scenario.faults.seed,
            )
        )
        sensor.set_name("stereo_sensor")
        builder.Connect(plant.get_body_poses_output_port(), sensor.get_input_port(0))

    if projective_model is None and CONTROLLERS[scenario.controller.name].needs_projective_model:
        from projservo_drake.identify import projective_model_for

        projective_model, _ = projective_model_for(scenario)
    reconstruction = None
    if projective_model is not None:
        reconstruction = builder.AddSystem(
            ProjectiveReconstruction(stereo=projective_model.stereo, n_markers=world.tool.n_markers)
        )
        reconstruction.set_name("projective_reconstruction")
        builder.Connect(sensor.GetOutputPort("observations"), reconstruction.get_input_port(0))

    goal_obs = goal_images(scenario, world, X_WT_goal, q_goal)
    goal_src = builder.AddSystem(ConstantVectorSource(goal_obs))
    goal_src.set_name("goal_images")

    setup = ControllerSetup(
        n_markers=world.tool.n_markers,
        rate_hz=s.rate_hz,
        q_lower=world.q_lower,
        q_upper=world.q_upper,
        v_limit=world.v_limit,
        on_face=world.tool.on_face,
        # The calibration, done before any faults.rig bump.
        cameras=cameras_of(scenario, bumped=False)[:2],
        scenario=scenario,
        projective_model=projective_model,
    )
    controller = builder.AddSystem(
        make_controller(scenario.controller.name, setup=setup, config=scenario.controller)
    )
    controller.set_name(scenario.controller.name)
    generator = None
    if getattr(controller, "needs_generator", False):
        generator = builder.AddSystem(
            TrajectoryGenerator(
                model=projective_model,
                on_face=world.tool.on_face,
                config=scenario.trajectory,
                rate_hz=s.rate_hz,
                offset_s=scenario.controller.delay_s,
            )
        )
        generator.set_name("trajectory_generator")
        target = builder.AddSystem(
            ConstantVectorSource(
                reconstruct(
                    projective_model.stereo, unpack_observation(goal_obs, world.tool.n_markers)
                )
            )
        )
        target.set_name("target_points")
        builder.Connect(reconstruction.get_output_port(0), generator.GetInputPort("points"))
        builder.Connect(target.get_output_port(), generator.GetInputPort("target_points"))
        builder.Connect(
            generator.GetOutputPort("guidance_object"), controller.GetInputPort("guidance")
        )
    demux = builder.AddSystem(Demultiplexer([n, n]))
    demux.set_name("joint_positions")
    builder.Connect(plant.get_state_output_port(world.arm), demux.get_input_port(0))
    builder.Connect(sensor.GetOutputPort("observations"), controller.GetInputPort("observations"))
    builder.Connect(goal_src.get_output_port(), controller.GetInputPort("goal_observations"))
    builder.Connect(demux.get_output_port(0), controller.GetInputPort("joint_positions"))
    guidance_log = None
    if generator is not None:
        builder.Connect(demux.get_output_port(0), generator.GetInputPort("joint_positions"))
        guidance_log = LogVectorOutput(
            generator.GetOutputPort("guidance"), builder, 1.0 / s.rate_hz
        )
        guidance_log.set_name("guidance_log")

    qdot = controller.GetOutputPort("joint_velocity_command")
    integrator = add_velocity_interface(builder, world, scenario, qdot)
    cv = scenario.convergence
    monitor = builder.AddSystem(
        GroundTruthMonitor(
            cameras=world.cameras,
            tool=world.tool,
            tool_body_index=world.tool_body.index(),
            X_WT_start=X_WT_start,
            X_WT_goal=X_WT_goal,
            period=1.0 / s.rate_hz,
            image_tol_px=cv.image_tol_px,
            marker_tol_m=cv.marker_tol_mm * 1e-3,
            hold_s=cv.hold_s,
            stop_when_converged=cv.stop_when_converged,
        )
    )
    monitor.set_name("ground_truth_monitor")
    builder.Connect(plant.get_body_poses_output_port(), monitor.GetInputPort("body_poses"))
    builder.Connect(plant.get_state_output_port(world.arm), monitor.GetInputPort("state"))
    builder.Connect(qdot, monitor.GetInputPort("command"))
    builder.Connect(controller.GetOutputPort("status"), monitor.GetInputPort("controller_status"))
    period = 1.0 / s.rate_hz
    monitor_log = LogVectorOutput(monitor.get_output_port(0), builder, period)
    monitor_log.set_name("monitor_log")
    observation_log = LogVectorOutput(sensor.GetOutputPort("observations"), builder, period)
    observation_log.set_name("observation_log")

    visualizer = None
    if meshcat is not None:
        from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams

        visualizer = MeshcatVisualizer.AddToBuilder(
            builder, world.scene_graph, meshcat, MeshcatVisualizerParams(publish_period=1 / 30)
        )
    diagram = builder.Build()
    diagram.set_name(f"projservo_{scenario.name}")
    return ClosedLoop(
        diagram=diagram,
        world=world,
        sensor=sensor,
        controller=controller,
        monitor=monitor,
        integrator=integrator,
        monitor_log=monitor_log,
        observation_log=observation_log,
        q_start=q_start,
        q_goal=q_goal,
        X_WT_start=X_WT_start,
        X_WT_goal=X_WT_goal,
        goal_observation=goal_obs,
        visualizer=visualizer,
        reconstruction=reconstruction,
        generator=generator,
        guidance_log=guidance_log,
    )


def initialize_context(loop: ClosedLoop, context) -> None:
    """Puts the arm at rest at the start configuration."""
    plant = loop.world.plant
    plant_ctx = plant.GetMyMutableContextFromRoot(context)
    plant.SetPositions(plant_ctx, loop.q_start)
    plant.SetVelocities(plant_ctx, np.zeros(plant.num_velocities()))
    int_ctx = loop.integrator.GetMyMutableContextFromRoot(context)
    loop.integrator.set_integral_value(int_ctx, loop.q_start)
