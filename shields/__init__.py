"""shields: the CBF trajectory-scaling safety shield (no simulator import).

    from shields import CBFShield
    env = CBFShield(gym.make("hri_envs/CooperativeTransport-v0"))

    from shields import ParallelCBFShield
    penv = ParallelCBFShield(hri_envs.cooperative_transport_v0.parallel_env())
"""

from shields.errors import IncompatibleEnvError, ShieldConfigError, ShieldError
from shields.filter import SafetyFilter, ShieldReport
from shields.parallel import ParallelCBFShield
from shields.params import CBFParams, ClearanceParams, StopParams
from shields.state import ControlCommand, ShieldState
from shields.wrappers import CBFShield, ShieldTimings

__all__ = [
    "CBFParams",
    "CBFShield",
    "ClearanceParams",
    "ControlCommand",
    "StopParams",
    "IncompatibleEnvError",
    "ParallelCBFShield",
    "SafetyFilter",
    "ShieldConfigError",
    "ShieldError",
    "ShieldReport",
    "ShieldState",
    "ShieldTimings",
]
