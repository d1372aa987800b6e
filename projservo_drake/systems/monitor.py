"""Ground-truth monitor: the metrics of a run, from the true plant state.

This block, alone with the sensor and the calibrated comparison laws, may read
the plant's poses and the camera calibration. It never feeds the loop.
"""

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from projservo_drake.control.monitor_math import TruthConstants, truth_sample
from projservo_drake.rig import MarkerProjection
from projservo_drake.systems.arm import TOOL_POSE_SIZE, tool_pose_input
from projservo_drake.world import ToolGeometry, face_normal_and_centre, marker_positions

#: The sample's fields in the vector's order (MonitorLayout's; _calc_sample concatenates them).
_FIELDS = (
    "marker_error_m",
    "image_error_px",
    "visibility_cosine",
    "out_of_image",
    "nan_command",
    "joint_speed",
    "q",
    "command",
    "centre",
    "tool_rotation",
    "centre_deviation_m",
    "true_px",
    "controller_status",
    "controller_step_us",
)


_SUCCEEDED = EventStatus.Succeeded()


class MonitorLayout:
    """Named slices of the monitor's sample vector (N markers, n joints)."""

    def __init__(self, n_markers: int, n_joints: int = 6):
        sizes = [
            ("marker_error_m", n_markers),
            ("image_error_px", 2 * n_markers),  # camera 1 then camera 2
            ("visibility_cosine", 2),
            ("out_of_image", 2),  # markers outside each image (count)
            ("nan_command", 1),
            ("joint_speed", n_joints),
            ("q", n_joints),
            ("command", n_joints),
            ("centre", 3),
            ("tool_rotation", 9),  # R_WT, row-major
            ("centre_deviation_m", 1),
            ("true_px", 4 * n_markers),  # u1, v1, u2, v2 (N each)
            ("controller_status", 1),
            ("controller_step_us", 1),
        ]
        self.slices = {}
        k = 0
        for name, n in sizes:
            self.slices[name] = slice(k, k + n)
            k += n
        self.size = k
        self.n_markers = n_markers

    def split(self, data: np.ndarray) -> dict:
        """Columns of a (size, T) log as a dict of (n, T) arrays."""
        return {name: data[s] for name, s in self.slices.items()}


class GroundTruthMonitor(LeafSystem):
    """Per-sample ground-truth errors and the convergence test.

    Inputs: ``body_poses`` (plant), ``state`` (plant [q, v]),
    ``command`` (joint velocity command, n), ``controller_status``
    ([code, step_us]); ``tool_pose`` (the tool body's pose alone,
    :func:`~projservo_drake.systems.arm.tool_pose_input`) is read instead of ``body_poses``
    when connected (the loop does for the kinematic arm).
    Output ``sample``: a vector laid out by :class:`MonitorLayout`.

    Discrete state ``[hold_start, converged_at]`` (s, -1 when unset), updated
    at ``period``: converged means every marker within ``image_tol_px`` of its
    goal in both images and within ``marker_tol_m`` in space, held for
    ``hold_s``. With ``stop_when_converged`` the update then ends the
    simulation (EventStatus.ReachedTermination). projection: a
    :class:`~projservo_drake.rig.MarkerProjection` of these cameras and markers to share
    (with the ideal sensor, which sees the same pose at a frame), else its own.
    """

    def __init__(
        self,
        *,
        cameras,
        tool: ToolGeometry,
        tool_body_index,
        X_WT_start,
        X_WT_goal,
        period: float,
        image_tol_px: float,
        marker_tol_m: float,
        hold_s: float,
        stop_when_converged: bool,
        n_joints: int = 6,
        projection: MarkerProjection | None = None,
    ):
        super().__init__()
        self._body_index = int(tool_body_index)
        self._n = n_joints
        self.layout = MonitorLayout(tool.n_markers, n_joints)
        self._goal_p = marker_positions(X_WT_goal, tool)
        self._goal_px2 = np.stack([cam.project(self._goal_p)[0] for cam in cameras])  # (2, 2, N)
        # Both cameras at once, camera 1 first; the projection shared with the sensor by the loop.
        self._projection = projection or MarkerProjection(cameras, tool.p_TM)
        stacked = self._projection.stacked
        self._truth = TruthConstants(
            goal_p=self._goal_p, goal_px=self._goal_px2, X_TF=tool.X_TF, p_WC=stacked.p_WC,
            bounds=stacked.bounds, c0=face_normal_and_centre(X_WT_start, tool)[1],
            c1=face_normal_and_centre(X_WT_goal, tool)[1],
        )  # fmt: skip
        self._sl_marker = self.layout.slices["marker_error_m"]
        self._sl_image = self.layout.slices["image_error_px"]
        if tuple(self.layout.slices) != _FIELDS:
            raise AssertionError("MonitorLayout and GroundTruthMonitor._calc_sample disagree")
        self._last_errors = (None, None)  # _errors_of's last pose and its errors
        self._tol = (image_tol_px, marker_tol_m, hold_s)
        # marker_error_m then image_error_px, adjacent in the sample, and their tolerances
        self._sl_errors = slice(self._sl_marker.start, self._sl_image.stop)
        if self._sl_marker.stop != self._sl_image.start:
            raise AssertionError("MonitorLayout: marker_error_m and image_error_px not adjacent")
        n_m = self._sl_marker.stop - self._sl_marker.start
        n_i = self._sl_image.stop - self._sl_image.start
        self._tol_errors = np.array([marker_tol_m] * n_m + [image_tol_px] * n_i, float)
        self._stop = stop_when_converged
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()])
        )
        self._state_in = self.DeclareVectorInputPort("state", 2 * n_joints)
        self._cmd_in = self.DeclareVectorInputPort("command", n_joints)
        self._status_in = self.DeclareVectorInputPort("controller_status", 2)
        self._tool_pose = self.DeclareVectorInputPort("tool_pose", TOOL_POSE_SIZE)
        # The sample depends on the inputs only, so the convergence update and the logger
        # at the same frame share one evaluation.
        self._sample = self.DeclareVectorOutputPort(
            "sample",
            BasicVector(self.layout.size),
            self._calc_sample,
            prerequisites_of_calc={
                self.input_port_ticket(p.get_index())
                for p in (
                    self._poses,
                    self._state_in,
                    self._cmd_in,
                    self._status_in,
                    self._tool_pose,
                )
            },
        )
        self._sample_cache = self._sample.cache_entry()
        self._conv = self.DeclareDiscreteState(np.array([-1.0, -1.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    def _calc_sample(self, context, output):
        # One call (control.monitor_math.truth_sample) on the projection shared with the sensor.
        X_WT = tool_pose_input(context, self._tool_pose, self._poses, self._body_index)
        p, uv, depth = self._projection(X_WT)  # (3, N), (2 cams, 2, N), (2, N)
        y = truth_sample(
            X_WT,
            p,
            uv,
            depth,
            self._state_in.Eval(context),
            self._cmd_in.Eval(context),
            self._status_in.Eval(context),
            self._truth,
        )
        # The convergence update's two errors at this pose (the sample's own slices).
        self._last_errors = (X_WT.tobytes(), (y[self._sl_marker], y[self._sl_image]))
        output.SetFromVector(y)

    def _errors_of(self, X_WT, p, uv):
        """marker_error_m and image_error_px of the markers ``p`` (3, N), pixels ``uv`` at
        tool pose X_WT; the last pose's kept (the convergence update asks for them again)."""
        key = X_WT.tobytes()
        last_key, errors = self._last_errors
        if key != last_key:
            d = p - self._goal_p
            e = uv - self._goal_px2
            img_err = np.sqrt((e * e).sum(axis=1)).ravel()
            if not math.isfinite(img_err.sum()):  # (a shortcut: nan_to_num keeps finite values)
                img_err = np.nan_to_num(img_err, nan=1e6, posinf=1e6)
            errors = (np.sqrt((d * d).sum(axis=0)), img_err)
            self._last_errors = (key, errors)  # one attribute, replaced at once
        return errors

    def _convergence_errors(self, context):
        """The sample's marker_error_m and image_error_px at ``context`` (they depend on the
        tool pose only): those of the logger's sample at this frame when the pose is the same,
        else computed (the dynamic loop, where the update sees the plant after its step at this
        time and the logger before it). (:meth:`_update` reads an up-to-date sample first.)"""
        X_WT = tool_pose_input(context, self._tool_pose, self._poses, self._body_index)
        p, uv, _ = self._projection(X_WT)
        return self._errors_of(X_WT, p, uv)

    def converged_at(self, context) -> float:
        """Start of the held convergence (s), or -1 when not converged."""
        return float(context.get_discrete_state(self._conv).get_value()[1])

    def _update(self, context, discrete_state):
        image_tol, marker_tol, hold = self._tol
        if not self._sample_cache.is_out_of_date(context):
            # The logger's sample at this frame (the kinematic loop): both errors in one test
            # (a max within its tolerance is every entry within it, NaN in neither).
            y = self._sample.Eval(context)
            ok = bool((y[self._sl_errors] <= self._tol_errors).all())
        else:
            marker_err, img_err = self._convergence_errors(context)
            ok = bool(marker_err.max() <= marker_tol and img_err.max() <= image_tol)
        hold_start0, converged_at0 = context.get_discrete_state(self._conv).get_value().tolist()
        hold_start, converged_at = hold_start0, converged_at0
        t = context.get_time()
        if converged_at < 0:
            if not ok:
                hold_start = -1.0
            elif hold_start < 0:
                hold_start = t
            if ok and t - hold_start >= hold - 1e-9:
                converged_at = hold_start
        if hold_start != hold_start0 or converged_at != converged_at0:
            # (discrete_state holds the state as it was: written only when it changes)
            discrete_state.get_mutable_vector(self._conv).set_value([hold_start, converged_at])
        if self._stop and converged_at >= 0:
            return EventStatus.ReachedTermination(self, "converged")
        return _SUCCEEDED
