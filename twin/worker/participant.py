"""Simulated participants: who the worker is (body size, speed, habits), drawn from a seeded distribution.

Consumes: an integer seed. Produces: ``Participant`` (a frozen dataclass of body dimensions and
behavioural traits) and ``population(n, seed)``, a deterministic list of distinct participants.

Body dimensions are derived from stature with the segment-length ratios of Winter's anthropometric
chart (D. A. Winter, *Biomechanics and Motor Control of Human Movement*, 4th ed., Wiley 2009, ch. 4,
Fig. 4.1, after Drillis & Contini 1966): upper arm 0.186 H, forearm 0.146 H, hand 0.108 H, shoulder
width 0.259 H, shoulder height 0.818 H, hip (greater trochanter) height 0.530 H, knee 0.285 H, ankle
0.039 H. Each person deviates from those ratios by a few per cent in ``sample``, as people do.

Behavioural traits (speed, reaction, pace, target choice, hesitation, change of mind, use of both hands)
are what HIP §IV leaves free to the worker ("complete freedom in choosing the pace, how many targets to
pick and which hand to use"). Their distributions are modelling assumptions, each stated at its draw.

Splitting people between training and evaluation: participants of ``population(n, seed_a)`` and
``population(m, seed_b)`` with ``seed_a != seed_b`` are different people.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Literal

import numpy as np

Hand = Literal["left", "right"]

# Winter (2009), Fig. 4.1: segment lengths as fractions of body height H.
UPPER_ARM_RATIO = 0.186
FOREARM_RATIO = 0.146
HAND_RATIO = 0.108
SHOULDER_WIDTH_RATIO = 0.259
SHOULDER_HEIGHT_RATIO = 0.818
HIP_HEIGHT_RATIO = 0.530
KNEE_HEIGHT_RATIO = 0.285
ANKLE_HEIGHT_RATIO = 0.039
NECK_HEIGHT_RATIO = 0.870  # chin / neck level
HEAD_CENTRE_RATIO = 0.936  # eye level, used for the head centre
HIP_WIDTH_RATIO = 0.191
FOOT_LENGTH_RATIO = 0.152

TARGET_POLICIES: tuple[str, ...] = ("nearest", "random", "sweep")
"""Target-choice policies, in the order of ``Participant.target_policy_weights``:
``nearest`` the apple nearest the picking hand, ``random`` any apple, ``sweep`` the left-most apple first
(left-to-right as the worker sees the bench)."""


def _positive(name: str, value: float) -> None:
    if not (value > 0 and np.isfinite(value)):
        raise ValueError(f"{name} must be positive and finite, got {value}")


def _probability(name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value}")


@dataclass(frozen=True)
class Participant:
    """One simulated worker. Lengths in metres, times in seconds, speeds in m/s, angles in radians.

    Construct directly for a hand-made person (limb lengths left ``None`` are derived from
    ``body_height_m`` with Winter's ratios) or with ``Participant.sample(seed)``.
    """

    seed: int
    """The seed this participant was drawn from (``Worker`` mixes it with its own seed for behaviour)."""
    body_height_m: float = 1.75
    """Stature H, m."""
    preferred_hand: Hand = "right"
    """The dominant hand, "left" or "right"."""
    peak_hand_speed_m_s: float = 1.2
    """Peak wrist speed of an ordinary reach, m/s; a reach of distance d lasts T = 1.875 d / v_peak
    (minimum-jerk), no shorter than ``min_reach_duration_s``."""
    min_reach_duration_s: float = 0.35
    """Shortest point-to-point movement, s (short moves are not made arbitrarily fast)."""
    reaction_time_s: float = 0.28
    """Delay between a stimulus (start signal, robot buffers full, target taken away) and the response, s."""
    pace_mean_s: float = 0.6
    """Mean pause after placing an apple before the next action, s."""
    pace_spread_s: float = 0.2
    """Standard deviation of that pause, s (the pause is drawn from a normal, truncated at 0)."""
    target_policy_weights: tuple[float, float, float] = (0.6, 0.2, 0.2)
    """Probabilities (sum 1) of choosing the next apple by each of ``TARGET_POLICIES``
    (nearest, random, left-to-right sweep), drawn anew for every pick."""
    hesitation_prob: float = 0.08
    """Probability that a reach for an apple stops part-way, pauses, then continues to the same apple."""
    hesitation_pause_s: float = 0.45
    """Mean length of that pause, s."""
    change_of_mind_prob: float = 0.05
    """Probability that a reach for an apple switches, mid-flight, to another apple."""
    both_hands_prob: float = 0.3
    """Probability, per pick, that the worker works with both hands: the hand on the apple's side takes it
    (not necessarily the preferred one) and the other hand, if free, starts on a second apple shortly
    after. Otherwise the preferred hand picks, unless the apple lies far on the other side of the body."""
    grasp_dwell_s: float = 0.3
    """Time to close the hand around an apple once there, s."""
    release_dwell_s: float = 0.2
    """Time to open the hand over the buffer, s."""
    press_dwell_s: float = 0.25
    """Time the finger holds the reset button down, s."""
    elbow_swivel_rad: float = 0.35
    """Swivel of the elbow about the shoulder-wrist axis, away from straight down toward the outside, rad."""
    max_trunk_lean_rad: float = 0.80
    """Largest forward lean of the trunk about the hips when reaching far, rad."""
    robot_clearance_m: float = 0.15
    """The worker does not start a reach for an apple that the robot is over, or past the robot: no part
    of the robot within this horizontal distance of the apple or of the straight line to it from the hand,
    m (people leave a robot's working point alone; the robot moving into them is what they do not foresee)."""
    upper_arm_m: float | None = None
    """Shoulder to elbow, m (default 0.186 H)."""
    forearm_m: float | None = None
    """Elbow to wrist, m (default 0.146 H)."""
    hand_m: float | None = None
    """Wrist crease to the tip of the middle finger, m (default 0.108 H)."""
    shoulder_width_m: float | None = None
    """Between the two shoulder joints, m (default 0.259 H)."""
    shoulder_height_m: float | None = None
    """Shoulder joints above the floor when standing upright, m (default 0.818 H)."""
    hip_height_m: float | None = None
    """Hip joints (pelvis centre) above the floor, m (default 0.530 H)."""

    def __post_init__(self) -> None:
        h = self.body_height_m
        _positive("body_height_m", h)
        defaults = {
            "upper_arm_m": UPPER_ARM_RATIO * h,
            "forearm_m": FOREARM_RATIO * h,
            "hand_m": HAND_RATIO * h,
            "shoulder_width_m": SHOULDER_WIDTH_RATIO * h,
            "shoulder_height_m": SHOULDER_HEIGHT_RATIO * h,
            "hip_height_m": HIP_HEIGHT_RATIO * h,
        }
        for name, value in defaults.items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, float(value))
            _positive(name, getattr(self, name))
        if self.preferred_hand not in ("left", "right"):
            raise ValueError(f"preferred_hand must be 'left' or 'right', got {self.preferred_hand!r}")
        for name in ("peak_hand_speed_m_s", "min_reach_duration_s", "reaction_time_s", "pace_mean_s",
                     "hesitation_pause_s", "grasp_dwell_s", "release_dwell_s", "press_dwell_s",
                     "max_trunk_lean_rad"):
            _positive(name, getattr(self, name))
        if self.pace_spread_s < 0:
            raise ValueError(f"pace_spread_s must be >= 0, got {self.pace_spread_s}")
        for name in ("hesitation_prob", "change_of_mind_prob", "both_hands_prob"):
            _probability(name, getattr(self, name))
        w = np.asarray(self.target_policy_weights, float)
        if w.shape != (3,) or (w < 0).any() or not np.isclose(w.sum(), 1.0):
            raise ValueError(f"target_policy_weights must be 3 non-negative numbers summing to 1, got {w}")
        if self.hip_height_m >= self.shoulder_height_m:
            raise ValueError("hip_height_m must be below shoulder_height_m")

    @property
    def other_hand(self) -> Hand:
        """The non-preferred hand."""
        return "left" if self.preferred_hand == "right" else "right"

    @property
    def arm_reach_m(self) -> float:
        """Shoulder to wrist with the arm straight, m."""
        return self.upper_arm_m + self.forearm_m

    @classmethod
    def sample(cls, seed: int) -> Participant:
        """One participant drawn from the distribution below; the same seed gives the same person."""
        rng = np.random.default_rng(seed)
        # Stature: half women, half men, adult means and spreads of the order of NCD-RisC (eLife 2016)
        # figures for European adults (about 1.64 m and 1.78 m, s.d. ~0.07 m).
        female = rng.random() < 0.5
        h = rng.normal(1.64, 0.065) if female else rng.normal(1.78, 0.07)
        h = float(np.clip(h, 1.50, 1.98))
        # Segment proportions vary between people by a few per cent around Winter's ratios.
        def jitter(ratio: float, sd: float = 0.025) -> float:
            return float(ratio * h * np.clip(rng.normal(1.0, sd), 0.93, 1.07))
        # About one person in ten is left-handed (Papadatou-Pastou et al., Psychol. Bull. 2020: ~10.6%).
        preferred: Hand = "left" if rng.random() < 0.106 else "right"
        # Peak wrist speed of fast, relaxed reaches at a bench: 0.8-1.6 m/s, lognormal around 1.15 m/s.
        peak = float(np.clip(rng.lognormal(np.log(1.15), 0.18), 0.8, 1.6))
        # Simple visual reaction time, ~0.2-0.4 s.
        reaction = float(np.clip(rng.normal(0.28, 0.045), 0.2, 0.4))
        pace_mean = float(np.clip(rng.lognormal(np.log(0.55), 0.45), 0.15, 2.0))
        pace_spread = float(pace_mean * rng.uniform(0.15, 0.5))
        weights = rng.dirichlet((2.0, 1.0, 1.0))
        weights = tuple(float(x) for x in weights / weights.sum())
        hesitation = float(np.clip(rng.beta(1.5, 14.0), 0.0, 0.35))  # mean ~0.1
        hesitation_pause = float(np.clip(rng.lognormal(np.log(0.4), 0.3), 0.15, 1.2))
        change = float(np.clip(rng.beta(1.2, 18.0), 0.0, 0.25))  # mean ~0.06
        both = float(rng.beta(2.0, 4.0))  # mean ~0.33
        grasp = float(np.clip(rng.normal(0.30, 0.06), 0.15, 0.5))
        release = float(np.clip(rng.normal(0.20, 0.04), 0.1, 0.35))
        press = float(np.clip(rng.normal(0.25, 0.05), 0.12, 0.45))
        swivel = float(np.clip(rng.normal(0.35, 0.10), 0.05, 0.7))
        # People bend further over a bench the taller they are (a 0.75 m bench is low for a tall
        # worker): about 45 degrees at 1.75 m, a few degrees more for every 10 cm of height.
        lean = float(np.clip(rng.normal(0.80, 0.08) + 0.8 * (h - 1.75), 0.55, 1.1))
        min_dur = float(np.clip(rng.normal(0.35, 0.04), 0.25, 0.5))
        person = cls(
            seed=int(seed),
            body_height_m=h,
            preferred_hand=preferred,
            peak_hand_speed_m_s=peak,
            min_reach_duration_s=min_dur,
            reaction_time_s=reaction,
            pace_mean_s=pace_mean,
            pace_spread_s=pace_spread,
            target_policy_weights=weights,  # type: ignore[arg-type]
            hesitation_prob=hesitation,
            hesitation_pause_s=hesitation_pause,
            change_of_mind_prob=change,
            both_hands_prob=both,
            grasp_dwell_s=grasp,
            release_dwell_s=release,
            press_dwell_s=press,
            elbow_swivel_rad=swivel,
            max_trunk_lean_rad=lean,
            upper_arm_m=jitter(UPPER_ARM_RATIO),
            forearm_m=jitter(FOREARM_RATIO),
            hand_m=jitter(HAND_RATIO),
            shoulder_width_m=jitter(SHOULDER_WIDTH_RATIO),
            shoulder_height_m=jitter(SHOULDER_HEIGHT_RATIO, 0.01),
            hip_height_m=jitter(HIP_HEIGHT_RATIO, 0.015),
        )
        # Drawn last, so that the traits above are those of earlier versions for the same seed.
        return replace(person, robot_clearance_m=float(rng.uniform(0.10, 0.20)))

    def as_dict(self) -> dict[str, object]:
        """The participant's fields as plain data (for run records)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def participant_seed(seed: int, index: int) -> int:
    """The seed of participant ``index`` of ``population(n, seed)`` (independent of n)."""
    ss = np.random.SeedSequence(int(seed), spawn_key=(int(index),))
    return int(ss.generate_state(1, dtype=np.uint64)[0])


def population(n: int, seed: int) -> list[Participant]:
    """``n`` distinct participants; participant i is the same whatever n is."""
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    people = [Participant.sample(participant_seed(seed, i)) for i in range(n)]
    if len({p.seed for p in people}) != n:  # 64-bit seeds: practically never
        raise RuntimeError("participant seed collision")
    return people
