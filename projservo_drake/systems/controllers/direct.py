"""The paper's direct control (section 5): directTHREE and directTWO as blocks.

They read the TrajectoryGenerator's ``guidance`` (the partition at the frame),
so ``needs_generator``; the pure laws are in :mod:`projservo_drake.control.direct`,
the finishing stage's blend in :mod:`projservo_drake.control.finish`.
"""

import numpy as np

from projservo_drake import laws
from projservo_drake.control.classical import stacked_pinv_law
from projservo_drake.control.direct import ControlError as DirectControlError
from projservo_drake.control.direct import FusedBranch, Reference, direct_three, direct_two
from projservo_drake.control.finish import blend, blend_factor
from projservo_drake.status import ControlFault, ControllerStatus
from projservo_drake.systems.controllers.base import ControllerBlock
from projservo_drake.systems.controllers.projective_image import model_image_rows

#: Pixels (both cameras) the finishing stage's image law needs (as the image-based laws).
FINISH_MIN_PIXELS = 4


class DirectLaw(ControllerBlock):
    """Base of the paper's direct control (section 5): reads the generator.

    Extra input ``guidance`` (abstract, the TrajectoryGenerator's
    ``guidance_object``): the partition at the current frame and joints, the
    fused rotation and, with ``trajectory.feed_forward``, the reference along
    the profile. A partition that is not ok (markers missing, singular, not
    reachable) latches the block's safety stop. The step time reported
    includes the generator's partition, computed on demand at this update.

    Finishing stage (``controller.finish: image``, the default; control.finish):
    where the generator's hand-over weight ``Guidance.finish.weight`` is > 0, the
    command blends the paper's law into the stacked pseudo-inverse of both
    cameras' image Jacobians on the identified model [12]-[13] (gain
    ``controller.finish_gain``, 1/s), so that the end point is set by the goal
    images. The weight is logged in the generator's ``guidance`` vector (slice
    ``finish``). ``finish: none``: the paper's law alone (the generator then
    computes no weight).
    """

    needs_projective_model = True
    needs_generator = True
    #: the block blends the generator's finishing stage (the diagram gives the generator a
    #: schedule, the metrics report the hand-over)
    finishes = True

    def __init__(self, *, setup, config, **kw):
        super().__init__(setup=setup, config=config, **kw)
        self._finish_gain = 1.0 if config is None else float(config.finish_gain)
        model = setup.projective_model
        self._modelled = None if model is None else np.all(np.isfinite(model.M_home), axis=0)
        self._M_home = None if model is None else np.nan_to_num(model.M_home)

    def compute_in(self, context, obs, goal, q):
        g = self.guidance(context)
        if g.status == ControllerStatus.NO_OBSERVATION:
            return np.zeros(self._n)
        if g.status != ControllerStatus.OK:
            raise ControlFault(g.status)
        try:
            qdot = self.law(g)
        except DirectControlError as e:
            raise ControlFault(ControllerStatus.INTERNAL_ERROR, str(e)) from None
        if g.finish is not None and blend_factor(g.finish.weight) > 0.0:
            qdot = blend(qdot, self.image_law(obs, goal, q), g.finish.weight)
        return qdot

    def image_law(self, obs, goal, q):
        """The finishing stage's law: the stacked pseudo-inverse on the identified model."""
        model = self.setup.projective_model
        J, e, _ = model_image_rows(
            model, self._M_home, self._modelled, obs, goal, q, FINISH_MIN_PIXELS
        )
        return stacked_pinv_law(J, e, self._finish_gain)


class DirectThree(DirectLaw):
    """directTHREE [26]-[27]: e = (τ, θr, θp), one gain each, three mechanisms.

    Gains: ``translation``, ``hinge``, ``planar`` (1/s).
    """

    name = "direct_three"
    default_gains = laws.BUILTIN["direct_three"].default_gains

    def law(self, g):
        gains = (self.gains["translation"], self.gains["hinge"], self.gains["planar"])
        ref = None
        if g.reference is not None:
            ref = Reference(g.reference.e_ref[:3], g.reference.de_ref[:3])
        return direct_three(g.partition, gains, reference=ref)


class DirectTwo(DirectLaw):
    """directTWO [28]-[32]: the two rotations fused, e = (τ, θs).

    Gains: ``translation``, ``rotation`` (1/s). With ``trajectory.visibility_coupling``
    the generator's visibility guard (``Guidance.guard``, control.direct) picks the
    motion: the fused rotation while it keeps the face visible with a margin, else the
    partition's translation, hinge and planar revolution (the rotation gain for both
    angles). The branch is in the generator's logged ``guidance`` vector (slice
    ``guard``), so the log shows what this law did at each frame.
    """

    name = "direct_two"
    default_gains = laws.BUILTIN["direct_two"].default_gains
    uses_fused_guard = True

    def law(self, g):
        gains = (self.gains["translation"], self.gains["rotation"])
        branch = FusedBranch.FUSED if g.guard is None else g.guard.branch
        ref = None
        if g.reference is not None:
            k = [0, 3] if branch == FusedBranch.FUSED else [0, 1, 2]
            ref = Reference(g.reference.e_ref[k], g.reference.de_ref[k])
        # The generator has fused the rotations already.
        return direct_two(
            g.partition,
            gains,
            g.ops_q,
            reference=ref,
            fused=(g.q_s, g.theta_s),
            branch=branch,
        )
