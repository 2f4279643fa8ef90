"""Tests of hri_envs.skeleton: the points, the capsules and the body's proportions.

The poses a walking human takes (gait, bone lengths, derivatives) are tested through the
humans that drive them, in test_human.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from hri_envs.errors import ConfigurationError
from hri_envs.skeleton import BONES, N_POINTS, POINT_NAMES, HumanBody


def test_points_and_bones() -> None:
    assert POINT_NAMES == (
        "head", "neck", "torso", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_hand",
        "r_hand", "l_hip", "r_hip", "l_knee", "r_knee", "l_foot", "r_foot",
    )  # fmt: skip
    assert 12 <= len(BONES) <= 16
    assert len({tuple(sorted(b)) for b in BONES}) == len(BONES)
    assert N_POINTS == 15
    assert all(0 <= i < 15 and 0 <= j < 15 and i != j for i, j in BONES)
    assert {i for b in BONES for i in b} == set(range(15))  # every point on a capsule
    radii = HumanBody().bone_radii()
    assert radii.shape == (len(BONES),) and (radii > 0).all() and (radii < 0.25).all()


def test_body_defaults_and_validation() -> None:
    body = HumanBody()
    assert body.height == pytest.approx(1.75)
    tall = body.scaled(1.90)
    assert tall.height == pytest.approx(1.90) and tall.hip_swing == body.hip_swing
    with pytest.raises(AttributeError):  # frozen
        body.thigh_length = 0.5  # type: ignore[misc]
    for bad in ({"thigh_length": -0.1}, {"shin_length": np.nan}, {"stride_length": 0.0},
                {"bob_depth": 0.1}):  # fmt: skip
        with pytest.raises(ConfigurationError):
            HumanBody(**bad)
