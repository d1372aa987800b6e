"""Cartesian trajectories of a partitioned task [23]-[24] and their visibility coupling.

``H_d(σ) = exp(τ(σ) Ĥt) exp(θr(σ) Ĥr) exp(θp(σ) Ĥp)`` [23] with ``τ(σ) = μt(σ) τ`` etc. [24]:
the translation is left-most so that the rotations (both about the current centre) do not bend
its straight line, the hinge before the planar revolution so that the latter keeps the face
plane. ``H_d(σ)`` acts on the current points: ``A(σ) = H_d(σ) A``, ``H_d(σ*) A ~ A*`` at the end.

Profiles μ: [0, ∞) -> [0, 1], monotone: linear ``σ / t*`` (saturating at 1), exponential
``1 - exp(-σ / t*)``, each optionally after a flat initial plateau (the paper's "very flat" start,
taken as exactly flat): rotation-first, translation-first, planar-first orders.

Visibility coupling (section 4.2, notes section 7): before the translation passes τ0 the hinge
must have re-oriented the face, and before the hinge passes θ0 the translation must have moved
it; μp is free. :func:`couple_visibility` enforces it by delaying the translation (rotation-first)
or the hinge (translation-first) by the shortest plateau, out of a grid, for which the sampled
trajectory keeps ``sign(a(σ) @ O_k)`` for both cameras; the visibility of a sample is exact (a
sign of a closed form), the sampling is the only approximation.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from projservo_drake.projective import lie

LINEAR = "linear"
EXPONENTIAL = "exponential"


@dataclass(frozen=True)
class Profile:
    """Monotone profile μ(σ) [24].

    kind: ``linear`` (μ = s / t*, saturating) or ``exponential`` (μ = 1 - exp(-s / t*)),
    with ``s = max(σ - plateau, 0)``.
    """

    # "linear" | "exponential"
    kind: str = LINEAR
    # time constant / duration t* (same unit as σ), > 0
    t_star: float = 1.0
    # flat initial plateau: μ = 0 for σ <= plateau
    plateau: float = 0.0

    def __post_init__(self):
        if self.kind not in (LINEAR, EXPONENTIAL):
            raise ValueError(f"unknown profile kind {self.kind!r}")
        if not self.t_star > 0.0 or not self.plateau >= 0.0:
            raise ValueError("t_star must be > 0 and plateau >= 0")

    def __call__(self, sigma) -> np.ndarray:
        s = np.maximum(np.asarray(sigma, float) - self.plateau, 0.0)
        if self.kind == LINEAR:
            return np.minimum(s / self.t_star, 1.0)
        return 1.0 - np.exp(-s / self.t_star)

    def rate(self, sigma) -> np.ndarray:
        """dμ/dσ."""
        sigma = np.asarray(sigma, float)
        s = sigma - self.plateau
        if self.kind == LINEAR:
            return np.where((s > 0.0) & (s < self.t_star), 1.0 / self.t_star, 0.0)
        return np.where(s > 0.0, np.exp(-np.maximum(s, 0.0) / self.t_star) / self.t_star, 0.0)

    def end(self) -> float:
        """σ at which μ reaches 1 (linear) or 1 - e^-5 (exponential)."""
        return self.plateau + self.t_star * (1.0 if self.kind == LINEAR else 5.0)


@dataclass(frozen=True)
class Profiles:
    """The three profiles (μt, μr, μp) of [24]."""

    translation: Profile = Profile()
    hinge: Profile = Profile()
    planar: Profile = Profile()

    def __call__(self, sigma) -> np.ndarray:
        """(3, ...) (μt, μr, μp) at σ."""
        return np.array([self.translation(sigma), self.hinge(sigma), self.planar(sigma)])

    def rates(self, sigma) -> np.ndarray:
        """(3, ...) dμ/dσ."""
        return np.array(
            [self.translation.rate(sigma), self.hinge.rate(sigma), self.planar.rate(sigma)]
        )

    def end(self) -> float:
        return max(self.translation.end(), self.hinge.end(), self.planar.end())


SIMULTANEOUS = "simultaneous"
TRANSLATION_FIRST = "translation-first"
ROTATION_FIRST = "rotation-first"
PLANAR_FIRST = "planar-first"


def ordered_profiles(order: str = SIMULTANEOUS, *, kind: str = LINEAR, t_star: float = 1.0):
    """Profiles for an order: the later parts wait on a plateau of length t* (linear) or 3 t*."""
    delay = t_star if kind == LINEAR else 3.0 * t_star
    p0 = Profile(kind, t_star)
    pd = Profile(kind, t_star, delay)
    if order == SIMULTANEOUS:
        return Profiles(p0, p0, p0)
    if order == TRANSLATION_FIRST:
        return Profiles(p0, pd, pd)
    if order == ROTATION_FIRST:
        return Profiles(pd, p0, p0)
    if order == PLANAR_FIRST:
        return Profiles(pd, pd, p0)
    raise ValueError(f"unknown order {order!r}")


def desired_displacement(partition, mu) -> np.ndarray:
    """H_d (4, 4) [23] for progress ``mu = (μt, μr, μp)`` (3,) of a Partition."""
    mt, mr, mp = (float(x) for x in mu)
    return (
        lie.translation_exp(partition.translation.H_hat, mt * partition.tau)
        @ lie.rotation_exp(partition.hinge.H_hat, mr * partition.theta_r)
        @ lie.rotation_exp(partition.planar.H_hat, mp * partition.theta_p)
    )


def desired_displacements(partition, mu) -> np.ndarray:
    """H_d (S, 4, 4) [23] for progress ``mu`` (3, S), vectorized over the samples."""
    I4 = np.eye(4)
    t = (mu[0] * partition.tau)[:, None, None]
    r = (mu[1] * partition.theta_r)[:, None, None]
    p = (mu[2] * partition.theta_p)[:, None, None]
    Ht, Hr, Hp = partition.translation.H_hat, partition.hinge.H_hat, partition.planar.H_hat
    Et = I4 + t * Ht
    Er = I4 + np.sin(r) * Hr + (1.0 - np.cos(r)) * (Hr @ Hr)
    Ep = I4 + np.sin(p) * Hp + (1.0 - np.cos(p)) * (Hp @ Hp)
    return Et @ Er @ Ep


@dataclass(frozen=True)
class TrajectorySample:
    """A sampled trajectory.

    sigma: (S,); points: (S, 4, N) ``H_d(σ) A``; face_planes: (S, 4) ``H_d(σ)^-T a``;
    visible: (S, k) per camera, sign of ``a(σ) @ O_k`` equal to the start; all_visible: bool.
    """

    sigma: np.ndarray
    points: np.ndarray
    face_planes: np.ndarray
    visible: np.ndarray
    all_visible: bool


def sample_trajectory(
    partition, A: np.ndarray, profiles: Profiles, optical_centres, sigmas
) -> TrajectorySample:
    """Sample ``A(σ) = H_d(σ) A`` [23] and the face's visibility from each optical centre.

    A: (4, N) current points (projective frame); optical_centres: sequence of (4,);
    sigmas: (S,) abscissae.
    """
    sigmas = np.asarray(sigmas, float)
    a = partition.face_plane
    O = np.array([np.asarray(o, float) for o in optical_centres])  # (k, 4)
    ref = np.sign(O @ a)
    H = desired_displacements(partition, profiles(sigmas))  # (S, 4, 4)
    points = H @ A
    planes = np.linalg.solve(H.transpose(0, 2, 1), np.broadcast_to(a, (len(sigmas), 4))[..., None])
    planes = planes[..., 0]
    visible = (planes @ O.T) * ref > 0.0
    return TrajectorySample(sigmas, points, planes, visible, bool(visible.all()))


def couple_visibility(
    partition,
    profiles: Profiles,
    optical_centres,
    *,
    samples: int = 200,
    delays=None,
) -> Profiles | None:
    """Shortest delay of the translation or of the hinge that keeps the face visible.

    Tries ``profiles`` as given, then the translation delayed by each plateau in ``delays``
    (rotation-first) and the hinge delayed likewise (translation-first), shortest first; returns
    the first Profiles whose sampled trajectory is visible from every camera, or None.
    delays: increasing plateaus (default: 0.05 .. 2 x the longer duration of the two parts).
    """
    span = max(profiles.translation.end(), profiles.hinge.end())
    if delays is None:
        delays = np.linspace(0.05, 2.0, 40) * span
    candidates = [profiles]
    for dl in delays:
        candidates.append(
            replace(profiles, translation=replace(profiles.translation, plateau=float(dl)))
        )
        candidates.append(replace(profiles, hinge=replace(profiles.hinge, plateau=float(dl))))
    A0 = partition.centre[:, None]
    for cand in candidates:
        sig = np.linspace(0.0, cand.end(), samples)
        if sample_trajectory(partition, A0, cand, optical_centres, sig).all_visible:
            return cand
    return None


def remaining_error(partition, mu) -> np.ndarray:
    """(3,) the reference error (1 - μ) (τ, θr, θp) left at progress μ (3,)."""
    return (1.0 - np.asarray(mu, float)) * partition.errors


__all__ = [
    "EXPONENTIAL",
    "LINEAR",
    "PLANAR_FIRST",
    "ROTATION_FIRST",
    "SIMULTANEOUS",
    "TRANSLATION_FIRST",
    "Profile",
    "Profiles",
    "TrajectorySample",
    "couple_visibility",
    "desired_displacement",
    "desired_displacements",
    "ordered_profiles",
    "remaining_error",
    "sample_trajectory",
]
