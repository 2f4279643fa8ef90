"""ParallelCBFShield: the CBF safety filter in front of a PettingZoo ParallelEnv.

The robots and the time scaler are filtered together: their actions form one
collective ``(c_ddot, delta_u)`` and one centralised QP (the same
:class:`~shields.filter.SafetyFilter` as :class:`~shields.wrappers.CBFShield`)
filters it every control tick, through the env's control-tick hook. Any other
agent's action (the human's) reaches the env untouched::

    from hri_envs import cooperative_transport_v0
    from shields import ParallelCBFShield

    env = ParallelCBFShield(cooperative_transport_v0.parallel_env(human="agent"))

Every agent's ``info`` gains ``info["shield"]`` (the keys of ``CBFShield``'s:
:func:`~shields.wrappers.summarize_reports` plus ``fallback_total``); the step's
other keys are kept.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from shields.filter import ShieldReport
from shields.params import CBFParams
from shields.qp import SolveFn
from shields.state import ControlCommand, ShieldState
from shields.wrappers import (
    check_shieldable,
    control_period,
    filter_control_tick,
    make_filter,
    step_shield_info,
    summarize_reports,
)

__all__ = ["ParallelCBFShield"]


class ParallelCBFShield(BaseParallelWrapper):
    """Filter the robots' and the scaler's actions of any policies through the CBF QP.

    Args:
        env: a ParallelEnv whose ``unwrapped`` provides the shield interface
            (``shield_state``, ``set_control_filter``, ``action_to_physical``,
            ``physical_to_action``; docs/ARCHITECTURE.md).
        params: CBF gains and solver settings; keyword overrides of
            :class:`shields.cbf.CBFParams` may be given instead (``gamma_F=2.0``).
        solve: optional solver injection (tests, custom backends).

    Attributes:
        filter: the :class:`SafetyFilter` (its ``counts`` and ``last`` result).
        tick_reports: the reports of the last step's control ticks.

    Raises:
        IncompatibleEnvError (TypeError): the env does not provide the interface.
    """

    def __init__(
        self,
        env: ParallelEnv,
        params: CBFParams | None = None,
        *,
        solve: SolveFn | None = None,
        **overrides: Any,
    ) -> None:
        check_shieldable(env.unwrapped)
        super().__init__(env)
        self.params, self.filter = make_filter(params, solve, overrides)
        self.filter.check_period(control_period(env.unwrapped))
        self.tick_reports: list[ShieldReport] = []
        env.unwrapped.set_control_filter(self._on_control_tick)

    @property
    def max_cycles(self) -> int:
        """The wrapped env's ``max_cycles`` (assignments reach the env)."""
        return self.env.max_cycles

    @max_cycles.setter
    def max_cycles(self, value: int) -> None:
        self.env.max_cycles = value

    def _on_control_tick(
        self, state: ShieldState, c_ddot: float, delta_u: np.ndarray
    ) -> ControlCommand:
        return filter_control_tick(self.filter, self.tick_reports, state, c_ddot, delta_u)

    def reset(self, seed: int | None = None, options: dict | None = None):
        self.tick_reports = []
        self.filter.start_episode()
        observations, infos = self.env.reset(seed=seed, options=options)
        return observations, {  # as CBFShield.reset: the summary of no tick
            agent: {**info, "shield": summarize_reports([])} for agent, info in infos.items()
        }

    def step(self, actions):
        self.tick_reports = []
        observations, rewards, terminations, truncations, infos = self.env.step(actions)
        return (
            observations, rewards, terminations, truncations,
            self._with_shield(infos, self.tick_reports),
        )

    def close(self) -> None:
        self.env.unwrapped.set_control_filter(None)
        super().close()

    def _with_shield(
        self, infos: dict[str, dict], reports: list[ShieldReport]
    ) -> dict[str, dict]:
        """Each agent's info with its own copy of ``info["shield"]`` (CBFShield.step's keys)."""
        return {
            agent: {**info, "shield": step_shield_info(self.filter, reports)}
            for agent, info in infos.items()
        }
