"""projservo_drake: stereo visual servoing in projective space on Drake.

Implements Ruf & Horaud, "Vision-based guidance and control of robots in
projective space" (ECCV 2000). Layers, lowest first:

- ``projservo_drake.projective`` and ``projservo_drake.control``: the paper's
  math as pure numpy/scipy/OpenCV functions (no Drake import);
  ``projservo_drake.laws``: the law registry (no Drake import);
- ``projservo_drake.systems``: Drake LeafSystems wrapping them;
- ``projservo_drake.diagram``, ``projservo_drake.scenario``,
  ``projservo_drake.simulate`` and ``projservo_drake.cli``: assembly,
  scenarios and the ``projservo`` command.

The public API (README, "Python API")::

    import projservo_drake as ps

    scenario = ps.load_scenario("diagrams/roll180.yaml", overrides=["duration_s=10"])
    result = ps.run_scenario(scenario, out_dir="results/mine")
    result.metrics["status"], result.log.series("monitor_q", "joint3")

    class MyLaw(ps.ControllerBlock):  # a law of one's own
        default_gains = {"lambda": 0.5}
        def compute(self, obs, goal, q): ...

    ps.register_controller("my_law", MyLaw)  # or controller.name: "mymodule:MyLaw"

Names are imported on first use, so ``import projservo_drake`` stays cheap.
"""

__version__ = "0.2.0"

#: public name -> the module that defines it
_API = {
    "load_scenario": "projservo_drake.scenario",
    "dump_scenario": "projservo_drake.scenario",
    "Scenario": "projservo_drake.scenario",
    "build_closed_loop": "projservo_drake.diagram",
    "ClosedLoop": "projservo_drake.diagram",
    "insert_after": "projservo_drake.diagram",
    "run_scenario": "projservo_drake.simulate",
    "RunResult": "projservo_drake.simulate",
    "load_log": "projservo_drake.logs",
    "RunLog": "projservo_drake.logs",
    "projective_model_for": "projservo_drake.identify",
    "ControllerBlock": "projservo_drake.systems.controllers.base",
    "ControllerSetup": "projservo_drake.systems.controllers.base",
    "LeafSystemController": "projservo_drake.systems.controllers.base",
    "register_controller": "projservo_drake.laws",
    "ControlFault": "projservo_drake.status",
    "ControllerStatus": "projservo_drake.status",
    "StereoObservation": "projservo_drake.observations",
    "UserError": "projservo_drake.errors",
    "ScenarioError": "projservo_drake.errors",
}

__all__ = sorted(_API)


def __getattr__(name):
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'projservo_drake' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
