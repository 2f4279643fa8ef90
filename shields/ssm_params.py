"""Parameters of speed-and-separation monitoring (ISO/TS 15066 clause 5.5.4).

The protective separation distance (ISO/TS 15066 eq. 1, constant-speed form)::

    S_p = S_h + S_r + S_s + C + Z_d + Z_r
    S_h = v_h (T_r + T_s)     the human's approach while the robots react and stop
    S_r = v_r T_r             the robots' travel during their reaction time
    S_s                       the robots' stopping distance (shields.ssm: the protective
                              brake of shields.brake at the present speed)
    C, Z_d, Z_r               intrusion distance, human and robot position uncertainty

with T_r = control period + ``controller_reaction_time`` and T_s the stop time of the
same braking law the CBF shield's protective stop uses. :class:`SSMParams` holds every
constant with its source; ``shields.ssm`` computes S_p from a ``ShieldState``, and the
envs report it in every step's ``info`` (``hri_envs.ssm_metric``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from shields.errors import ShieldConfigError

HumanSpeedMode = Literal["constant", "measured"]
HUMAN_SPEED_MODES: tuple[str, ...] = ("constant", "measured")

#: ISO 13855 (clause 6, K = 1600 mm/s): the walking approach speed to assume when the
#: person's speed is not monitored (ISO/TS 15066 5.5.4.2.3 takes it for v_h).
ISO13855_WALKING_SPEED = 1.6
#: ISO 13855 intrusion distance of sensing that detects the body but not the hand or
#: arm (detection capability above 40 mm): the arm's reach, C = 850 mm.
ISO13855_BODY_INTRUSION = 0.85


def iso13855_hand_intrusion(detection_capability: float) -> float:
    """ISO 13855's intrusion distance C = 8 (d - 14 mm), >= 0, for a detection capability
    d <= 40 mm (the sensing sees the hand), in m; ShieldConfigError above 40 mm."""
    d_mm = 1000.0 * float(detection_capability)
    if not math.isfinite(d_mm) or d_mm < 0.0 or d_mm > 40.0 + 1e-9:
        raise ShieldConfigError(
            f"ISO 13855's C = 8 (d - 14) needs a detection capability 0 <= d <= 0.040 m, got "
            f"{detection_capability} (above 40 mm use ISO13855_BODY_INTRUSION = 0.85 m)"
        )
    return max(0.0, 8.0 * (d_mm - 14.0)) / 1000.0


#: The skeleton tracker this suite assumes sees every limb, hands included: ISO 13855's
#: hand-detection clause with d = 40 mm, the coarsest it covers.
DEFAULT_DETECTION_CAPABILITY = 0.040


@dataclass(frozen=True)
class SSMParams:
    """Constants of the protective separation distance (module docstring), SI units.

    Attributes:
        human_speed: v_h in ``"constant"`` mode, m/s. Default 1.6 m/s: ISO 13855's
            walking speed, which ISO/TS 15066 5.5.4.2.3 prescribes when the person's
            speed is not monitored.
        human_speed_mode: ``"constant"`` (v_h = human_speed, the standard's form for an
            unmonitored person) or ``"measured"`` (v_h = the human's measured closing
            speed on the robots, from its mean point velocity, >= 0: ISO/TS 15066 allows
            the monitored directed speed).
        controller_reaction_time: the safety controller's reaction time, s; T_r is the
            control period (the command sampled once per tick) plus this. 0.05 s, the
            reaction time the CBF shield's supervisor assumes (StopParams.reaction_time),
            typical of a safety PLC's cycle plus a safe-torque-off response.
        intrusion: C, m. Default 0.208 m: ISO 13855's C = 8 (d - 14 mm) for a
            detection capability d = 40 mm (:func:`iso13855_hand_intrusion`), since the
            tracked skeleton includes the hands; 0.85 m (ISO13855_BODY_INTRUSION) is
            ISO 13855's value for sensing that sees only the body.
        human_uncertainty: Z_d, m. 0.05 m: the position error of a 3D-camera skeleton
            tracker at a few metres (the simulation itself measures exactly).
        robot_uncertainty: Z_r, m. 0.02 m: a mobile base's localisation error (arm
            encoders add well under 1 mm).
        torque_margin: fraction of tau_max the stopping brake holds back; 0.02 as the CBF
            shield's (CBFParams.torque_margin), so both are judged with the same brake.
        release_margin: the SSM shield restarts held robots once the separation exceeds
            S_p at rest by this much, m.
        release_time: ... for this long, s.
    """

    human_speed: float = ISO13855_WALKING_SPEED
    human_speed_mode: HumanSpeedMode = "constant"
    controller_reaction_time: float = 0.05
    intrusion: float = 0.208
    human_uncertainty: float = 0.05
    robot_uncertainty: float = 0.02
    torque_margin: float = 0.02
    release_margin: float = 0.05
    release_time: float = 0.5

    def __post_init__(self) -> None:
        for name in ("human_speed", "controller_reaction_time", "intrusion",
                     "human_uncertainty", "robot_uncertainty", "release_margin",
                     "release_time"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not (
                    math.isfinite(value) and value >= 0.0):
                raise ShieldConfigError(
                    f"SSMParams.{name} must be a finite number >= 0, got {value!r}")
        if self.human_speed_mode not in HUMAN_SPEED_MODES:
            raise ShieldConfigError(
                f"SSMParams.human_speed_mode must be one of {HUMAN_SPEED_MODES}, "
                f"got {self.human_speed_mode!r}")
        m = self.torque_margin
        if isinstance(m, bool) or not isinstance(m, int | float) or not 0.0 <= m < 1.0:
            raise ShieldConfigError(f"SSMParams.torque_margin must be in [0, 1), got {m!r}")

    def reaction_time(self, dt: float) -> float:
        """T_r for a control period dt, s."""
        return float(dt) + self.controller_reaction_time

    @property
    def fixed_terms(self) -> float:
        """C + Z_d + Z_r, m."""
        return self.intrusion + self.human_uncertainty + self.robot_uncertainty
