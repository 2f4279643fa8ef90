"""``SSMShield`` / ``ParallelSSMShield``: the SSM filter (shields.ssm_filter) in front of any
policy, installed through the CBF shield's hook; they report ``info["shield"]`` with the CBF
shield's keys (``shields.wrappers``) plus ``separation``, ``ssm_margin`` and
``c_dot_allowed``. The shield imports nothing from an env: it reads a ShieldState.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import gymnasium as gym
from gymnasium.utils import RecordConstructorArgs
from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from shields.errors import ShieldConfigError
from shields.parallel import ParallelShieldWrapper
from shields.ssm import SSM_INFO_KEYS
from shields.ssm_filter import SSMFilter, SSMReport
from shields.ssm_params import SSMParams
from shields.wrappers import (
    ShieldHookMixin,
    ShieldTimings,
    check_shieldable,
    control_period,
    step_shield_info,
    summarize_reports,
)

__all__ = ["ParallelSSMShield", "SSMShield"]


def _ssm_step_info(flt: SSMFilter, reports: list[SSMReport], timings: bool) -> dict[str, Any]:
    """``info["shield"]``: the CBF shield's keys (step_shield_info) plus the separation
    (last tick), the smallest ssm_margin and the last c_dot_allowed."""
    summary = step_shield_info(flt, reports, timings=timings)
    if reports:
        summary["separation"] = float(reports[-1].separation)
        summary["ssm_margin"] = float(min(r.ssm_margin for r in reports))
        summary["c_dot_allowed"] = float(reports[-1].c_dot_allowed)
    else:
        summary.update(dict.fromkeys(SSM_INFO_KEYS, None))
    return _nan_to_none(summary)


def _nan_to_none(summary: dict[str, Any]) -> dict[str, Any]:
    """What the SSM shield does not compute (lower_margin, a field the env did not attach)
    is None, not NaN: info must compare equal between two runs of the same seed."""
    return {k: None if isinstance(v, float) and math.isnan(v) else v
            for k, v in summary.items()}


def _ssm_reset_info(timings: bool) -> dict[str, Any]:
    return {**summarize_reports([], timings=timings), **dict.fromkeys(SSM_INFO_KEYS, None)}


class _SSMHooks(ShieldHookMixin):
    """ShieldHookMixin with the SSM report's extra keys."""

    def _step_info(self) -> dict[str, Any]:
        return _ssm_step_info(self.filter, self.tick_reports, self.record_timings)

    def _reset_info(self) -> dict[str, Any]:
        return _ssm_reset_info(self.record_timings)

    def _setup(self, env: Any, params: SSMParams | None, timings: bool) -> None:
        self.params = params if params is not None else SSMParams()
        self.filter = SSMFilter(self.params)
        self.filter.check_period(control_period(env.unwrapped))
        self.record_timings = bool(timings)
        self.timings = ShieldTimings()
        self.tick_reports = []
        self._install_hook()


class SSMShield(_SSMHooks, gym.Wrapper, RecordConstructorArgs):
    """Speed-and-separation monitoring in front of any policy (Gymnasium).

    The drop-in alternative to :class:`shields.CBFShield`: the same env interface, hook
    and ``info["shield"]`` keys (plus ``separation``, ``ssm_margin``, ``c_dot_allowed``).

    Args:
        env: an env whose ``unwrapped`` provides the shield interface.
        params: :class:`SSMParams`; keyword overrides of its fields may be given instead
            (``human_speed_mode="measured"``).
        timings: also put the step's wall-clock times in ``info["shield"]``.

    Raises:
        IncompatibleEnvError (TypeError): the env does not provide the interface.
    """

    def __init__(self, env: gym.Env, params: SSMParams | None = None, *,
                 timings: bool = False, **overrides: Any) -> None:
        check_shieldable(env.unwrapped)
        RecordConstructorArgs.__init__(self, params=params, timings=timings,
                                       _disable_deepcopy=True, **overrides)
        gym.Wrapper.__init__(self, env)
        self._setup(env, _params(params, overrides), timings)

    def reset(self, **kwargs):
        self.tick_reports = []
        self._install_hook()
        self.filter.start_episode()
        obs, info = self.env.reset(**kwargs)
        return obs, {**info, "shield": self._reset_info()}

    def step(self, action):
        self.tick_reports = []
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, {**info, "shield": self._step_info()}

    def close(self):
        self._remove_hook()
        super().close()


class ParallelSSMShield(_SSMHooks, ParallelShieldWrapper, RecordConstructorArgs):
    """Speed-and-separation monitoring in front of a PettingZoo ParallelEnv.

    The robots' and the scaler's actions form one collective (c_ddot, delta_u), filtered
    every control tick as by :class:`SSMShield`; any other agent's action (the human's)
    passes untouched. Every agent's info gains ``info["shield"]``.
    """

    def __init__(self, env: ParallelEnv, params: SSMParams | None = None, *,
                 timings: bool = False, **overrides: Any) -> None:
        check_shieldable(env.unwrapped)
        RecordConstructorArgs.__init__(self, params=params, timings=timings,
                                       _disable_deepcopy=True, **overrides)
        BaseParallelWrapper.__init__(self, env)
        self._setup(env, _params(params, overrides), timings)


def _params(params: SSMParams | None, overrides: dict[str, Any]) -> SSMParams:
    if params is not None and overrides:
        raise TypeError("give either params or keyword overrides, not both")
    if params is not None:
        if not isinstance(params, SSMParams):
            raise ShieldConfigError(f"params must be an SSMParams, got {params!r}")
        return params
    known = {f.name for f in dataclasses.fields(SSMParams)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise TypeError(f"unknown SSMParams fields {unknown}; known: {sorted(known)}")
    return SSMParams(**overrides)
