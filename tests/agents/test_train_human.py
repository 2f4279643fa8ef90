"""agents.train_human (issue 7): train, save, load and evaluate an adversarial human."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from agents.errors import InputError
from agents.train_human import (
    HUMAN_MODEL_FILE,
    HumanAdversaryEnv,
    evaluate_against_human,
    load_human,
    train_human,
)
from hri_envs.core import CELL_FIELD_MIN

TRAIN_STEPS = 128
SHORT_CYCLES = 32


def test_the_single_agent_view_is_a_gymnasium_env():
    # unshielded: the shield's info carries wall-clock solve times, never bit-identical
    check_env(HumanAdversaryEnv(shield=False, max_cycles=SHORT_CYCLES), skip_render_check=True)
    env = HumanAdversaryEnv(shield=True, max_cycles=SHORT_CYCLES)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    # standing still before the robots start (t < 3 s): F is constant over the step
    obs, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
    margin = (info["safety_field"] - CELL_FIELD_MIN) / CELL_FIELD_MIN
    assert reward == pytest.approx(-margin, rel=1e-9)
    assert "shield" in info and not terminated
    env.close()


def test_train_save_load_evaluate(tmp_path):
    result = train_human(TRAIN_STEPS, tmp_path, seed=0, shield=True, max_cycles=SHORT_CYCLES,
                         ppo_kwargs={"n_steps": 64, "batch_size": 32, "n_epochs": 2})
    assert result.model_path == tmp_path / HUMAN_MODEL_FILE
    assert result.model_path.is_file() and result.steps == TRAIN_STEPS
    model = load_human(tmp_path)
    action, _ = model.predict(np.zeros(28, np.float32), deterministic=True)
    assert action.shape == (2,)
    for shield in (True, False):
        ev = evaluate_against_human(result.model_path, shield=shield, max_cycles=SHORT_CYCLES)
        assert ev.human.startswith("learned:") and ev.shield == shield
        assert np.isfinite(ev.field_min) and ev.field_min <= ev.field_mean
        assert ev.human_return is not None and ev.human_return < 0.0
    baseline = evaluate_against_human(None, shield=True, max_cycles=SHORT_CYCLES)
    assert baseline.human == "scripted" and baseline.human_return is None
    assert baseline.robot_caused_violation_ticks == 0


def test_bad_inputs(tmp_path):
    with pytest.raises(InputError, match="steps"):
        train_human(0, tmp_path)
    with pytest.raises(InputError, match="no human model"):
        load_human(tmp_path / "missing.zip")
    with pytest.raises(InputError, match="episodes"):
        evaluate_against_human(None, episodes=0)
    with pytest.raises(InputError, match="max_cycles"):
        HumanAdversaryEnv(env_kwargs={"max_cycles": 3})


@pytest.mark.slow
def test_a_longer_training_lowers_the_field(tmp_path):
    """A few thousand steps: the learned human (from BS1) drives F-bar lower than the
    scripted one (3072 steps, about 5 minutes on a shared core: min 69.3 vs 70.0, mean
    121.2 vs 129.5 against the shielded robots)."""
    start = evaluate_against_human(None, shield=True)
    result = train_human(4096, tmp_path, seed=0, shield=True)
    learned = evaluate_against_human(result.model_path, shield=True)
    assert learned.field_min < start.field_min
