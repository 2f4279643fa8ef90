"""The braking oracle of DESIGN.md 5: the floor for robot-caused violations.

A robot-caused violation is *unavoidable* when no admissible control could have
prevented it: an oracle that brakes at the torque limits from the moment the human
starts the manoeuvre still has it. :class:`BrakingOracle` is that oracle as a
Gymnasium wrapper: until ``brake_from`` (simulated s) it runs the CBF shield, so its
state when the manoeuvre starts is the shielded run's; from the first control tick
after that instant (the first on which a controller that reads the state can have
seen the human move: at a tick that falls on ``brake_from`` itself the human is still
at rest, and braking there would need foreknowledge) it applies the
shield's protective brake (``shields.brake.protective_brake``: joint space, one
common rate, the largest the torque rows allow) and holds the robots at rest, whatever
the policy asks. Its ``robot_caused_violation_ticks`` are the floor that the shield
must reach or beat on the same scenario (tests/shields/test_guarantee.py).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from shields import CBFParams, CBFShield
from shields.brake import protective_brake
from shields.state import ControlCommand, ShieldState


class BrakingOracle(CBFShield):
    """The CBF shield until ``brake_from`` s of simulated time, then the protective brake.

    Args:
        env: a shieldable env (``hri_envs/CooperativeTransport-v0``).
        brake_from: simulated time (s) at which the human starts the manoeuvre; the
            brake starts on the first control tick strictly after it.
        params: the shield's parameters (the brake uses their torque margin).
    """

    def __init__(self, env: gym.Env, brake_from: float, params: CBFParams | None = None) -> None:
        if not np.isfinite(brake_from) or brake_from < 0.0:
            raise ValueError(f"brake_from must be a finite time >= 0 s, got {brake_from!r}")
        super().__init__(env, params)
        self.brake_from = float(brake_from)
        self._ticks = 0

    def reset(self, **kwargs):
        self._ticks = 0
        return super().reset(**kwargs)

    def _on_control_tick(self, state: ShieldState, c_ddot: float, delta_u: np.ndarray):
        t = self._ticks * state.dt
        self._ticks += 1
        if t <= self.brake_from + 1e-9:
            return super()._on_control_tick(state, c_ddot, delta_u)
        brake = protective_brake(state, self.params.torque_margin)
        return ControlCommand(brake.c_ddot, brake.delta_u, protective_stop=True)
