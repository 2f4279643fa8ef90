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
other keys are kept. As with ``CBFShield``, wall-clock times are on
``wrapper.timings`` and in ``info`` only with ``timings=True``.
"""

from __future__ import annotations

from typing import Any

from gymnasium.utils import RecordConstructorArgs
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from shields.filter import ShieldReport
from shields.params import CBFParams
from shields.qp import SolveFn
from shields.wrappers import (
    ShieldHookMixin,
    ShieldTimings,
    check_shieldable,
    control_period,
    make_filter,
)

__all__ = ["ParallelCBFShield"]


class ParallelShieldWrapper(BaseParallelWrapper):
    """The ParallelEnv side of a shield wrapper (ParallelCBFShield, ParallelSSMShield):
    ``max_cycles`` passed through, the hook reinstalled and the filter's episode started
    on reset, ``info["shield"]`` in every agent's info, the hook removed on close. The
    shield itself (``filter``, ``_install_hook``, ``_reset_info``, ``_step_info``) comes
    from the hook mixin of the subclass."""

    @property
    def max_cycles(self) -> int:
        """The wrapped env's ``max_cycles`` (assignments reach the env)."""
        return self.env.max_cycles

    @max_cycles.setter
    def max_cycles(self, value: int) -> None:
        self.env.max_cycles = value

    def reset(self, seed: int | None = None, options: dict | None = None):
        self.tick_reports = []
        self._install_hook()
        self.filter.start_episode()
        observations, infos = self.env.reset(seed=seed, options=options)
        return observations, {  # as CBFShield.reset: the summary of no tick
            agent: {**info, "shield": self._reset_info()} for agent, info in infos.items()
        }

    def step(self, actions):
        self.tick_reports = []
        observations, rewards, terminations, truncations, infos = self.env.step(actions)
        return observations, rewards, terminations, truncations, self._with_shield(infos)

    def close(self) -> None:
        self._remove_hook()
        super().close()

    def _with_shield(self, infos: dict[str, dict]) -> dict[str, dict]:
        """Each agent's info with its own copy of ``info["shield"]`` (CBFShield.step's keys)."""
        return {agent: {**info, "shield": self._step_info()} for agent, info in infos.items()}


class ParallelCBFShield(ShieldHookMixin, ParallelShieldWrapper, RecordConstructorArgs):
    """Filter the robots' and the scaler's actions of any policies through the CBF QP.

    Args:
        env: a ParallelEnv whose ``unwrapped`` provides the shield interface
            (``shield_state``, ``set_control_filter``, ``action_to_physical``,
            ``physical_to_action``; docs/ARCHITECTURE.md).
        params: CBF gains and solver settings; keyword overrides of
            :class:`shields.cbf.CBFParams` may be given instead (``gamma_F=2.0``).
        solve: optional solver injection (tests, custom backends).
        timings: also put the step's wall-clock times in ``info["shield"]``.
        robust: tighten the shield by the env's declared perception bounds (as
            :class:`~shields.wrappers.CBFShield`'s ``robust``).

    Attributes:
        filter: the :class:`SafetyFilter` (its ``counts`` and ``last`` result).
        tick_reports: the reports of the last step's control ticks.
        timings: :class:`~shields.wrappers.ShieldTimings`, running wall-clock statistics.

    Raises:
        IncompatibleEnvError (TypeError): the env does not provide the interface.
    """

    def __init__(
        self,
        env: ParallelEnv,
        params: CBFParams | None = None,
        *,
        solve: SolveFn | None = None,
        timings: bool = False,
        robust: bool = False,
        **overrides: Any,
    ) -> None:
        check_shieldable(env.unwrapped)
        RecordConstructorArgs.__init__(
            self, params=params, solve=solve, timings=timings, robust=robust,
            _disable_deepcopy=True, **overrides,
        )
        BaseParallelWrapper.__init__(self, env)
        self.params, self.filter = make_filter(params, solve, overrides, env=env.unwrapped,
                                               robust=robust)
        self.filter.check_period(control_period(env.unwrapped))
        self.record_timings = bool(timings)
        self.timings = ShieldTimings()
        self.tick_reports: list[ShieldReport] = []
        self._install_hook()

