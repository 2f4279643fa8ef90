"""The RLlib engine's env side and command line, without Ray (runs in the main test env).

What the env runners build (agents.rllib_env) is plain PettingZoo + numpy, so its
transforms are checked here; the Ray run itself is tests/agents/test_rllib_train.py
(in the rllib venv, `make test-rllib`).
"""

from __future__ import annotations

import contextlib
import io
import json
import sys

import numpy as np
import pytest

from agents.cli import EXIT_INPUT_ERROR, main
from agents.errors import InputError
from agents.policies import PaperController
from agents.rllib_env import (
    HUMAN_POLICY,
    ROBOT_POLICY,
    SCALER_POLICY,
    EnvSettings,
    build_parallel_env,
    policy_of,
    team_action,
    team_agent_observations,
)
from hri_envs import cooperative_transport_v0 as ct

ROBOTS = ("robot_0", "robot_1", "robot_2")
SHORT = {"max_cycles": 3}


def test_agents_map_to_three_policies():
    assert [policy_of(a) for a in (*ROBOTS, ct.SCALER, ct.HUMAN)] == [
        ROBOT_POLICY, ROBOT_POLICY, ROBOT_POLICY, SCALER_POLICY, HUMAN_POLICY]
    with pytest.raises(KeyError):
        policy_of("drone_0")


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"human": "ghost"}, "human must be one of"),
    ({"residual": "oracle"}, "unknown residual base policy 'oracle'"),
    ({"env_kwargs": {"human": "agent"}}, "env_kwargs may not set 'human'"),
])
def test_env_settings_reject_bad_input(kwargs, message):
    with pytest.raises(InputError, match=message):
        EnvSettings(**kwargs)


def test_settings_round_trip_through_the_env_config():
    settings = EnvSettings(human="agent", shield=False, residual=None, env_kwargs=SHORT)
    assert EnvSettings.from_config(settings.to_config()) == settings
    assert settings.parallel_kwargs()["human"] == "agent"
    assert settings.parallel_kwargs()["fidelity"] == "ideal"  # RLLIB_ENV_KWARGS


@pytest.fixture(scope="module")
def self_play_env():
    env = build_parallel_env(EnvSettings(human="agent", env_kwargs=SHORT))
    yield env
    env.close()


def test_the_runners_env_is_shielded_with_scaled_team_observations(self_play_env):
    env = self_play_env
    obs, infos = env.reset(seed=3)
    assert set(obs) == {*ROBOTS, ct.SCALER, ct.HUMAN}
    for agent, o in obs.items():
        assert env.observation_space(agent).contains(o), agent
    assert "shield" in infos[ct.SCALER]
    raw = env.unwrapped._observations()
    assert np.array_equal(obs[ct.HUMAN], raw[ct.HUMAN])  # the human's view passes as is
    views = team_agent_observations(raw[ct.SCALER], ROBOTS, ct.SCALER, scale_obs=True)
    for agent in (*ROBOTS, ct.SCALER):  # the same transform the rllib:DIR policy applies
        np.testing.assert_array_equal(views[agent], obs[agent])
        np.testing.assert_array_equal(views[agent][119:], raw[agent][119:])  # one-hot


def test_the_episode_end_carries_the_team_return(self_play_env):
    env = self_play_env
    env.reset(seed=0)
    total, steps = 0.0, 0
    while env.agents:
        actions = {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents}
        _, rewards, _, _, infos = env.step(actions)
        total += rewards[ct.SCALER]
        steps += 1
        assert ("episode" in infos[ct.SCALER]) == (not env.agents)
    assert infos[ct.HUMAN]["episode"] == {"r": pytest.approx(total), "l": steps}
    assert steps == SHORT["max_cycles"]


def test_a_zero_residual_is_the_paper_controller():
    adapted = build_parallel_env(EnvSettings(shield=False, scale_obs=False, env_kwargs=SHORT))
    plain = ct.parallel_env(**EnvSettings(env_kwargs=SHORT).parallel_kwargs())
    a_obs, _ = adapted.reset(seed=1)
    p_obs, _ = plain.reset(seed=1)
    paper = PaperController()
    while plain.agents:
        zero = {a: np.zeros(adapted.action_space(a).shape, np.float32) for a in adapted.agents}
        a_obs, *_ = adapted.step(zero)
        p_obs, *_ = plain.step(plain.unwrapped.split_team_action(
            paper.predict(p_obs[ct.SCALER])[0]))
        for agent in p_obs:
            np.testing.assert_array_equal(a_obs[agent], p_obs[agent])
    adapted.close()
    plain.close()


def test_team_action_clips_each_agent_then_the_sum():
    actions = {ct.SCALER: np.array([2.0]), **{r: np.full(8, -3.0) for r in ROBOTS}}
    base = np.full(25, 0.5)
    a = team_action(actions, ROBOTS, ct.SCALER, base)
    assert a.shape == (25,) and a.dtype == np.float32
    assert a[0] == 1.0 and np.all(a[1:] == -0.5)
    assert np.all(team_action(actions, ROBOTS, ct.SCALER, None)[1:] == -1.0)


# ---------------------------------------------------------------------- command line
def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """main(argv) in-process; returns (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def _one_line_error(argv, tmp_path) -> str:
    code, stdout, stderr = run_cli(argv)
    assert code == EXIT_INPUT_ERROR, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert "Traceback" not in stdout + stderr
    assert not (tmp_path / "out").exists()
    return lines[0]


@pytest.mark.parametrize(("extra", "message"), [
    (["--num-env-runners", "0"], "must be at least 1, got 0"),
    (["--envs-per-runner", "0"], "must be at least 1, got 0"),
    (["--algo", "sac"], "--engine rllib trains PPO only"),
    (["--n-envs", "2"], "--n-envs is for --engine sb3"),
    (["--address", "127.0.0.1:1", "--engine", "sb3"], "--address need(s) --engine rllib"),
    (["--human", "agent", "--engine", "sb3"], "--human need(s) --engine rllib"),
])
def test_bad_rllib_options_are_one_line_and_exit_2(extra, message, tmp_path):
    argv = ["train", "--timesteps", "10", "--out", str(tmp_path / "out")]
    engine = [] if "--engine" in extra else ["--engine", "rllib"]
    assert message in _one_line_error([*argv, *engine, *extra], tmp_path)


def _fake_run(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text(json.dumps({
        "engine": "rllib", "env": EnvSettings().to_config(), "policies": ["robot", "scaler"],
    }))
    return run


@pytest.mark.parametrize("argv", [
    ["train", "--engine", "rllib", "--timesteps", "10"],
    ["compare", "--policy", "rllib:RUN"],
    ["compare", "--human", "rllib:RUN"],
])
def test_rllib_commands_without_the_extra_say_so_in_one_line(argv, tmp_path, monkeypatch):
    for name in ("ray", "ray.rllib"):
        monkeypatch.setitem(sys.modules, name, None)  # import fails as if not installed
    run = _fake_run(tmp_path)
    argv = [a.replace("RUN", str(run)) for a in argv]
    line = _one_line_error([*argv, "--out", str(tmp_path / "out")], tmp_path)
    assert line.endswith("needs the rllib extra (ray is missing): pip install 'hri-envs[rllib]'")


@pytest.mark.parametrize(("spec", "message"), [
    ("rllib:{tmp}/nowhere", "no RLlib run at"),
    ("rllib:{tmp}/notarun", "is not an RLlib run"),
])
def test_a_missing_rllib_run_is_one_line(spec, message, tmp_path):
    (tmp_path / "notarun").mkdir()
    (tmp_path / "notarun" / "run.json").write_text(json.dumps({"engine": "sb3"}))
    line = _one_line_error(["compare", "--policy", spec.format(tmp=tmp_path),
                            "--out", str(tmp_path / "out")], tmp_path)
    assert message in line
