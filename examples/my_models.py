"""A sensor model of one's own, as a diagram extension (see ``custom_sensor.py``).

``hide_one_marker(builder, loop)`` is an ``extend`` callback: named in a scenario
(``extend: ["my_models:hide_one_marker"]``) it runs in every process that builds the loop.
It puts :class:`HideMarker` after the stereo sensor with ``projservo_drake.insert_after``, so
that the reconstruction, the controller and the observation log all read camera 1 without
marker 7 (an occluder in front of the left camera, say).
"""

import numpy as np
from pydrake.systems.framework import LeafSystem

from projservo_drake import insert_after

HIDDEN = 7  # a marker off the tool's face: the direct laws still have their face


class HideMarker(LeafSystem):
    """Camera 1 does not see marker ``k``: its pixels NaN, its valid flag 0 (the observation
    layout of ``projservo_drake.observations``: u1, v1, u2, v2, valid1, valid2, t)."""

    def __init__(self, n_markers: int, k: int = HIDDEN):
        super().__init__()
        size = 6 * n_markers + 1
        self._entries = (k, n_markers + k)  # u1, v1 of marker k
        self._valid = 4 * n_markers + k  # valid1 of marker k
        self.DeclareVectorInputPort("observations_in", size)
        self.DeclareVectorOutputPort("observations", size, self._calc)

    def _calc(self, context, output):
        x = self.get_input_port().Eval(context).copy()
        for i in self._entries:
            x[i] = np.nan
        x[self._valid] = 0.0
        output.SetFromVector(x)


def hide_one_marker(builder, loop):
    """The ``extend`` callback: HideMarker between the sensor and everything it feeds."""
    system = HideMarker(loop.world.tool.n_markers)
    system.set_name("hide_marker_7_in_camera_1")
    insert_after(builder, loop.sensor.GetOutputPort("observations"), system)
