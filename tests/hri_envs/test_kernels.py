"""The compiled kernels of hri_envs against their numpy references (~1e-12).

Forward kinematics (hri_envs.kinematics_kernel) over many random configurations and
velocities, well outside the workspace the env visits too.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hri_envs.cell import WorkCell
from hri_envs.errors import ConfigurationError
from hri_envs.formation import initial_configuration
from hri_envs.kinematics import forward_kinematics

Q0, _ = initial_configuration(WorkCell())
RTOL = 1e-12


def assert_same_result(new, ref, rtol=RTOL):
    for f in dataclasses.fields(ref):
        a, b = getattr(new, f.name), getattr(ref, f.name)
        assert a.shape == b.shape, f.name
        scale = np.abs(b).max() + 1e-300
        assert np.abs(a - b).max() <= rtol * scale, f.name


@pytest.mark.parametrize("spread", [0.1, 1.0, 3.0])
def test_compiled_kinematics_matches_numpy(spread):
    rng = np.random.default_rng(int(10 * spread))
    for n in (1, 3, 5):
        for _ in range(30):
            q = np.resize(Q0, (n, 8)) + rng.normal(0.0, spread, (n, 8))
            qd = rng.normal(0.0, 2.0 * spread, (n, 8))
            assert_same_result(forward_kinematics(q, qd),
                               forward_kinematics(q, qd, backend="numpy"))


def test_compiled_kinematics_at_rest_and_qd_none():
    new = forward_kinematics(Q0)
    ref = forward_kinematics(Q0, np.zeros_like(Q0), backend="numpy")
    assert_same_result(new, ref)
    assert not new.seg_v0.any() and not new.seg_jdqd1.any()


def test_unknown_kinematics_backend_is_refused():
    with pytest.raises(ConfigurationError, match="backend"):
        forward_kinematics(Q0, backend="c")
