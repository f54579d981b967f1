"""A Kinect-V2-like body-tracking noise model: what a skeleton tracker would report for the true joints.

Consumes, each frame: the true joint positions ((N, 3), m, world frame; by default the 25
``BODY_JOINTS``), the frame interval dt (s) and an optional occlusion mask ((N,) bool, True where the
twin's camera cannot see the joint). Produces ``TrackedBody``: reported positions (N, 3), ``tracked``
(N,) bool and ``confidence`` (N,) in [0, 1] -- the fields of ``proto.sensors.SkeletonJoint``.

The model, per joint j and axis:

* Noise standard deviation grows with depth d from the camera (along its optical axis):
  ``sigma_j(d) = scale_j * sigma_ref_m * (d / ref_depth_m) ** depth_exponent``, by default 1.5 cm at
  1.5 m, growing quadratically. The 1-2 cm figure at 1.5 m is within the joint-position spread that
  Wang, Kurillo, Ofli & Bajcsy report for Kinect V2 against optical motion capture ("Evaluation of pose
  tracking accuracy in the first and second generations of Microsoft Kinect", IEEE ICHI 2015; they fit
  a Gaussian-plus-uniform mixture to the per-joint offsets); the quadratic growth with distance is the
  random-error law of Kinect depth (Khoshelham & Elberink, "Accuracy and resolution of Kinect depth data
  for indoor mapping applications", Sensors 12(2), 2012). The constants are modelling assumptions,
  exposed in ``TrackingNoiseParams``. Extremities are noisier (hands, thumbs, hand tips, feet) than the
  trunk (``joint_scale``).
* Two components, each an AR(1) process ``n_t = rho n_{t-1} + sqrt(1 - rho^2) xi_t`` with
  ``rho = exp(-dt / tau)`` and unit-variance ``xi``, scaled by the depth law above: an offset of
  ``sigma_ref_m`` that drifts slowly (``correlation_time_s``, 0.5 s: the skeleton fit's error depends on
  the pose, so it changes as the body moves, not from frame to frame) and a fast jitter of ``jitter_ref_m``
  (``jitter_correlation_time_s``, nearly white at 30 Hz). The stationary standard deviation is the
  root-sum-square of the two whatever dt. The split matters to anything that differentiates positions:
  a standing worker's joints read at a few tenths of a m/s, as a Kinect's do, not at 1 m/s, which one
  3 cm white-ish noise would give at the cell's 2.2 m.
* Dropouts: a tracked joint starts a dropout with probability ``1 - exp(-dropout_rate_hz dt)`` a frame,
  lasting an exponential time of mean ``dropout_mean_s``.
* Occluded (mask) or dropped-out joints are reported with ``tracked=False``, ``confidence`` =
  ``inferred_confidence``, and an inferred position: the last (smoothed) tracked estimate extrapolated
  with its smoothed velocity, the velocity decaying with ``extrapolation_decay_s`` (so the joint comes to a hold),
  plus the jitter ``inferred_noise_factor`` times larger. A joint never yet tracked is inferred around
  the truth (the tracker's body model) with that larger jitter.

Seeded: ``TrackingNoise(seed=...)`` gives the same output for the same inputs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from proto.sensors import BODY_JOINTS, SkeletonJoint


@dataclass(frozen=True)
class TrackingNoiseParams:
    """Constants of the tracking noise model (metres, seconds)."""

    sigma_ref_m: float = 0.015
    """Per-axis standard deviation of a trunk joint's slowly drifting offset at ``ref_depth_m``, m."""
    ref_depth_m: float = 1.5
    depth_exponent: float = 2.0
    min_depth_m: float = 0.5
    """Depths are clamped below at this (Kinect V2 range starts at 0.5 m)."""
    correlation_time_s: float = 0.5
    """Time constant of the slowly drifting offset (AR(1)), s."""
    jitter_ref_m: float = 0.003
    """Per-axis standard deviation of the fast jitter of a trunk joint at ``ref_depth_m``, m."""
    jitter_correlation_time_s: float = 0.02
    """Time constant of the fast jitter (AR(1)), s."""
    dropout_rate_hz: float = 0.05
    """Rate at which a tracked joint drops out, per joint, per second."""
    dropout_mean_s: float = 0.2
    inferred_noise_factor: float = 2.0
    """Jitter of an inferred joint, as a multiple of its tracked jitter."""
    inferred_confidence: float = 0.3
    tracked_confidence: float = 1.0
    extrapolation_decay_s: float = 0.15
    """Velocity of an inferred joint decays with this time constant (held position in the limit)."""


def joint_scale(name: str) -> float:
    """Noise multiplier of a joint: hands and feet jitter more than the trunk."""
    if any(k in name for k in ("hand_tip", "thumb")):
        return 1.8
    if "hand" in name or "wrist" in name:
        return 1.4
    if any(k in name for k in ("foot", "ankle")):
        return 1.5
    if any(k in name for k in ("elbow", "knee", "head")):
        return 1.1
    return 1.0


@dataclass(frozen=True)
class TrackedBody:
    """One frame of tracker output."""

    names: tuple[str, ...]
    positions: np.ndarray
    """(N, 3) reported positions, m."""
    tracked: np.ndarray
    """(N,) bool, False where the position was inferred (occluded or dropped out)."""
    confidence: np.ndarray
    """(N,) in [0, 1]."""

    def skeleton_joints(self) -> list[SkeletonJoint]:
        """As ``proto.sensors.SkeletonJoint`` list, for a ``Skeleton`` message."""
        return [
            SkeletonJoint(name=n, xyz_m=(float(p[0]), float(p[1]), float(p[2])), confidence=float(c),
                          tracked=bool(tr))
            for n, p, c, tr in zip(self.names, self.positions, self.confidence, self.tracked, strict=True)
        ]


class TrackingNoise:
    """A seeded Kinect-V2-like tracker: ``observe(true_positions, dt, occluded)`` once a frame."""

    def __init__(self, camera_position, camera_forward=None, *, seed: int = 0,
                 names: Sequence[str] = BODY_JOINTS, params: TrackingNoiseParams = TrackingNoiseParams()):
        self.camera_position = np.asarray(camera_position, float).reshape(3)
        self.camera_forward = None
        if camera_forward is not None:
            f = np.asarray(camera_forward, float).reshape(3)
            self.camera_forward = f / np.linalg.norm(f)
        self.names = tuple(names)
        self.params = params
        self.rng = np.random.default_rng(seed)
        n = len(self.names)
        self._scale = np.array([joint_scale(x) for x in self.names])
        self._ar = self.rng.standard_normal((n, 3))  # the offset, started in its stationary distribution
        self._jitter = self.rng.standard_normal((n, 3))  # the jitter, likewise
        self._dropout_left = np.zeros(n)
        self._anchor: np.ndarray | None = None  # smoothed tracked reports, advanced while inferred
        self._vel = np.zeros((n, 3))  # smoothed velocity of the reports
        self._prev_out: np.ndarray | None = None
        self._ever_tracked = np.zeros(n, bool)

    def depth(self, positions: np.ndarray) -> np.ndarray:
        """Depth (m) of each point from the camera: along its optical axis if known, else the range."""
        rel = np.asarray(positions, float) - self.camera_position
        d = rel @ self.camera_forward if self.camera_forward is not None else np.linalg.norm(rel, axis=-1)
        return np.maximum(d, self.params.min_depth_m)

    def _depth_law(self, positions: np.ndarray) -> np.ndarray:
        pr = self.params
        return self._scale * (self.depth(positions) / pr.ref_depth_m) ** pr.depth_exponent

    def sigma(self, positions: np.ndarray) -> np.ndarray:
        """(N,) per-axis noise standard deviation of tracked joints at these positions (offset and jitter
        together), m."""
        pr = self.params
        return self._depth_law(positions) * float(np.hypot(pr.sigma_ref_m, pr.jitter_ref_m))

    def observe(self, true_positions, dt: float, occluded=None) -> TrackedBody:
        """The tracker's report of one frame; ``dt`` is the time since the previous frame (s)."""
        pr = self.params
        x = np.asarray(true_positions, float)
        n = len(self.names)
        if x.shape != (n, 3):
            raise ValueError(f"true_positions must be ({n}, 3), got {x.shape}")
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        occ = np.zeros(n, bool) if occluded is None else np.asarray(occluded, bool).reshape(n)
        # Jitter.
        rho = float(np.exp(-dt / pr.correlation_time_s))
        self._ar = rho * self._ar + np.sqrt(1.0 - rho * rho) * self.rng.standard_normal((n, 3))
        rho_j = float(np.exp(-dt / pr.jitter_correlation_time_s))
        self._jitter = rho_j * self._jitter + np.sqrt(1.0 - rho_j * rho_j) * self.rng.standard_normal((n, 3))
        law = self._depth_law(x)[:, None]
        noise = law * (pr.sigma_ref_m * self._ar + pr.jitter_ref_m * self._jitter)
        noisy = x + noise
        # Dropouts.
        self._dropout_left = np.maximum(self._dropout_left - dt, 0.0)
        start = (self._dropout_left <= 0) & (self.rng.random(n) < 1.0 - np.exp(-pr.dropout_rate_hz * dt))
        self._dropout_left[start] = self.rng.exponential(pr.dropout_mean_s, int(start.sum()))
        dropped = self._dropout_left > 0
        tracked = ~(occ | dropped)
        # Inferred joints: the last tracked estimate carried on with its (decaying) velocity, plus the
        # same correlated jitter, larger.
        out = noisy
        if self._anchor is None:
            self._anchor = noisy.copy()
        inferred = ~tracked
        never = inferred & ~self._ever_tracked
        self._anchor[never] = x[never]
        if inferred.any():
            decay = float(np.exp(-dt / pr.extrapolation_decay_s))
            self._anchor[inferred] += self._vel[inferred] * dt
            self._vel[inferred] *= decay
            out = noisy.copy()
            out[inferred] = self._anchor[inferred] + pr.inferred_noise_factor * noise[inferred]
        if self._prev_out is not None:
            # While tracked, the anchor follows the reports smoothed (a tracker's filtered estimate), and
            # its velocity is the smoothed rate of change of that estimate.
            step = 0.4 * (out[tracked] - self._anchor[tracked])
            self._anchor[tracked] += step
            self._vel[tracked] = 0.8 * self._vel[tracked] + 0.2 * step / dt
        else:
            self._anchor[tracked] = out[tracked]
        self._prev_out = out
        self._ever_tracked |= tracked
        conf = np.where(tracked, pr.tracked_confidence, pr.inferred_confidence)
        return TrackedBody(names=self.names, positions=out, tracked=tracked, confidence=conf.astype(float))
