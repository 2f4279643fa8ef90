"""Speed-and-separation monitoring (ISO/TS 15066 5.5.4) as a metric of every control tick.

Each tick's protective separation distance S_p (``shields.ssm.protective_separation``:
the human's approach over the robots' reaction and stopping time, their travel while
reacting, their stopping distance under the protective brake at their present speed,
the intrusion distance and both position uncertainties; constants in
``shields.ssm_params.SSMParams``) is compared with the true human-robot distance:
``ssm_margin = min_distance - S_p``. A tick with ``min_distance < S_p`` is an SSM
violation, counted per tick like the F-bar violations (``ssm_violation_ticks``). The
stopping time comes from ``shields.brake.protective_brake`` on the env's own M(q),
h(q, qdot) and qdot, the brake the CBF shield's protective stop applies, so every arm
is judged against the same robot.

The metric uses the default SSMParams (v_h = 1.6 m/s, unmonitored) unless the core
carries another in ``core.ssm_params``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hri_envs.core import STOPPED_SPEED
from shields.brake import brake_stop_time, protective_brake
from shields.dict_init import dict_init
from shields.ssm import Separation, fastest_point_speed, protective_separation, separation
from shields.ssm_params import SSMParams

#: A tick violates SSM when min_distance < S_p (1 - SSM_VIOLATION_RTOL).
SSM_VIOLATION_RTOL = 1e-6
DEFAULT_SSM_PARAMS = SSMParams()


@dict_init  # built every control tick (shields.dict_init)
@dataclass(frozen=True)
class SSMSample:
    """One tick's SSM measure.

    Attributes:
        separation: S_p and its terms.
        margin: min_distance - S_p, m (inf without a human).
        violation: min_distance < S_p (relative tolerance SSM_VIOLATION_RTOL).
        moving_violation: a violation while the robots are not stopped (some joint
            faster than hri_envs.core.STOPPED_SPEED): one the robots take part in; a
            person who walks up to stopped robots makes the others.
    """

    separation: Separation
    margin: float
    violation: bool
    moving_violation: bool = False


def ssm_params(core) -> SSMParams:
    """The SSMParams the metric of ``core`` uses."""
    return getattr(core, "ssm_params", None) or DEFAULT_SSM_PARAMS


def measure(core) -> SSMSample:
    """The SSM sample of ``core``'s present state (the end of its last tick)."""
    p = ssm_params(core)
    if p.human_speed_mode == "constant":
        # v_h is a constant: S_p needs only the brake's stop time and the fastest point
        mass, bias = core.sim.current_dynamics()
        t_s = brake_stop_time(core.qd, mass, bias, core.limits.tau_max, p.torque_margin,
                              core.dt)
        kin = core.kin
        sep = separation(p, core.dt, t_s, float(p.human_speed),
                         fastest_point_speed(kin.seg_v0, kin.seg_v1))
    else:  # the measured closing speed needs the capsule clearances of the whole state
        state = core.shield_state(true_human=True)  # a metric: the true human
        sep = protective_separation(state, p, brake=protective_brake(state, p.torque_margin))
    distance = float(core.min_distance)
    margin = distance - sep.total if math.isfinite(distance) else math.inf
    violation = bool(distance < sep.total * (1.0 - SSM_VIOLATION_RTOL))
    moving = core.max_joint_speed > STOPPED_SPEED
    return SSMSample(separation=sep, margin=margin, violation=violation,
                     moving_violation=violation and moving)


def ssm_info(samples: list[SSMSample]) -> dict:
    """The SSM keys of one step's ``info`` from its ticks' samples."""
    last = samples[-1]
    margin, violations, moving = samples[0].margin, 0, 0
    for s in samples:  # one pass (the minimum as min() keeps it: the first, then smaller)
        if s.margin < margin:
            margin = s.margin
        violations += s.violation
        moving += s.moving_violation
    return {
        "ssm_separation": float(last.separation.total),
        "ssm_margin": float(margin),
        "ssm_violation": bool(violations > 0),
        "ssm_violation_ticks": int(violations),
        "ssm_moving_violation_ticks": int(moving),
        "ssm_terms": last.separation.to_info(),
    }
