"""projservo_drake: stereo visual servoing in projective space on Drake.

Implements Ruf & Horaud, "Vision-based guidance and control of robots in
projective space" (ECCV 2000). Layers, lowest first:

- ``projservo_drake.projective`` and ``projservo_drake.control``: the paper's
  math as pure numpy/scipy/OpenCV functions (no Drake import);
- ``projservo_drake.systems``: Drake LeafSystems wrapping them;
- ``projservo_drake.diagram``, ``projservo_drake.scenario``,
  ``projservo_drake.simulate`` and ``projservo_drake.cli``: assembly,
  scenarios and the ``projservo`` command.
"""

__version__ = "0.1.0"
