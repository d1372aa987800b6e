"""ProjectiveReconstruction: pixels in, oriented projective points out.

Two estimators, both with the identified, uncalibrated cameras only (no Euclidean
calibration):

- ``triangulation``: every marker triangulated alone,
  :meth:`projservo_drake.projective.stereo.ProjectiveStereo.triangulate_linear` (paper [1];
  notes section 1);
- ``structure``: the identified marker structure fitted as one projective displacement to every
  pixel of both images (:mod:`projservo_drake.projective.structure_fit`), so that a marker's
  depth noise is not read as a tilt of the face.
"""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from projservo_drake.observations import observation_size, points_size
from projservo_drake.projective.stereo import noise_gate_px, reconstruct_points

#: A triangulated marker whose reprojection misses its detection by more than
#: this (px, either camera) is an outlier: a wrong detection in one image is
#: almost never on the epipolar line of the right one. Noise of 0.5 px gives
#: residuals of about 0.4 px; a marker swap or a stray blob gives tens of px.
#: The floor of the gate: with the scenario's pixel noise the gate is
#: ``noise_gate_px(MAX_REPROJECTION_PX, noise_px)`` (6 sigma when that is larger),
#: unless a gate is given explicitly.
MAX_REPROJECTION_PX = 3.0


class ProjectiveReconstruction(LeafSystem):
    """Triangulates every marker seen by both cameras.

    Input ``observations``: (6 N + 1,) stereo observation.
    Output ``points``: (5 N + 1,) ``[M (4 N, marker-major), valid (N), t_capture]``
    with ``M`` the oriented projective points (first camera's depth scale > 0)
    in the identified frame; a marker not seen by both cameras, or whose
    reprojection misses its detections by more than ``max_reprojection_px``
    (an outlier), is invalid. ``max_reprojection_px`` None (the default): the gate
    scales with the noise, ``noise_gate_px(MAX_REPROJECTION_PX, noise_px)``; a number is
    used as given.
    The output depends on the input only (the sensor holds it between frames).

    structure: a :class:`~projservo_drake.projective.structure_fit.MarkerStructure` of the
    same model: the points are then the fitted structure (:func:`reconstruct_structure`, pixel
    noise ``noise_px`` for its weights) instead of triangulated markers.
    """

    def __init__(
        self,
        *,
        stereo,
        n_markers: int,
        max_reprojection_px: float | None = None,
        structure=None,
        noise_px: float = 1.0,
    ):
        super().__init__()
        self._stereo = stereo
        self._max_px = _gate(max_reprojection_px, noise_px)
        self._structure = structure
        self._noise_px = noise_px
        self._sigma = _sigma(noise_px)
        self._fit = None
        if structure is not None:  # the fit's weights and gate bound once
            self._fit = structure.points_reconstructor(
                sigma_px=self._sigma, max_reprojection_px=self._max_px
            )
        self._n = n_markers
        self._in = self.DeclareVectorInputPort("observations", observation_size(n_markers))
        self.DeclareVectorOutputPort(
            "points",
            BasicVector(points_size(n_markers)),
            self._calc,
            prerequisites_of_calc={self.input_port_ticket(self._in.get_index())},
        )

    def _calc(self, context, output):
        x = self._in.Eval(context)
        N = self._n
        # The observation's fields as views (observations.unpack_observation's layout).
        m1, m2 = x[: 2 * N].reshape(2, N), x[2 * N : 4 * N].reshape(2, N)
        valid1, valid2, t = x[4 * N : 5 * N] > 0.5, x[5 * N : 6 * N] > 0.5, float(x[6 * N])
        if self._structure is None:
            stereo = self._stereo
            out = reconstruct_points(stereo.P1, stereo.P2, m1, m2, valid1 & valid2, t, self._max_px)
        else:
            out = self._fit(m1, m2, valid1, valid2, t)
        output.SetFromVector(out)


def reconstruct(
    stereo, obs, max_reprojection_px: float | None = None, *, noise_px: float = 0.0
) -> np.ndarray:
    """Packed points of a stereo observation (see ProjectiveReconstruction).

    The same vector as ``pack_points(M, valid, t_capture)``: every marker seen by both cameras
    triangulated alone (:func:`projservo_drake.projective.stereo.reconstruct_points`); markers
    whose reprojection residual exceeds ``max_reprojection_px`` are reported invalid (outlier
    rejection). ``max_reprojection_px`` None: ``noise_gate_px(MAX_REPROJECTION_PX, noise_px)``
    (noise_px: the observation's pixel noise).
    """
    return reconstruct_points(
        stereo.P1,
        stereo.P2,
        obs.m1,
        obs.m2,
        obs.valid_both,
        obs.t_capture,
        _gate(max_reprojection_px, noise_px),
    )


def reconstruct_structure(
    structure, stereo, obs, noise_px: float, max_reprojection_px: float | None = None
) -> np.ndarray:
    """Packed points of a stereo observation from the fitted marker structure.

    ``H M_home`` of the displacement fitted to every valid pixel of both cameras
    (:meth:`MarkerStructure.reconstruct_points`: :meth:`MarkerStructure.fit`, weights
    ``1 / noise_px²``, pixels missing the fit by more than ``max_reprojection_px`` rejected as
    outliers; None: ``noise_gate_px(MAX_REPROJECTION_PX, noise_px)``). A marker is valid
    where it was detected by both cameras and kept by the fit, as with the triangulation (same
    validity, better values). When the fit is impossible (fewer
    than 3 markers seen by both cameras), the triangulation of :func:`reconstruct` is returned
    instead (the structure's cameras are the model's, ``stereo``'s).
    """
    return structure.reconstruct_points(
        obs.m1,
        obs.m2,
        obs.valid1,
        obs.valid2,
        obs.t_capture,
        sigma_px=_sigma(noise_px),
        max_reprojection_px=_gate(max_reprojection_px, noise_px),
    )


def _gate(max_reprojection_px, noise_px) -> float:
    """The reprojection gate: as given, or None for the noise's (noise_gate_px)."""
    if max_reprojection_px is None:
        return noise_gate_px(MAX_REPROJECTION_PX, noise_px)
    return float(max_reprojection_px)


def _sigma(noise_px: float) -> float:
    return max(float(noise_px), 1e-3)
