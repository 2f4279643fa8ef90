"""shields: the CBF trajectory-scaling safety shield (no simulator import).

    from shields import CBFShield
    env = CBFShield(gym.make("hri_envs/CooperativeTransport-v0"))
"""

from shields.cbf import CBFParams
from shields.errors import IncompatibleEnvError, ShieldConfigError, ShieldError
from shields.filter import SafetyFilter, ShieldReport
from shields.state import ShieldState
from shields.wrappers import CBFShield

__all__ = [
    "CBFParams",
    "CBFShield",
    "IncompatibleEnvError",
    "SafetyFilter",
    "ShieldConfigError",
    "ShieldError",
    "ShieldReport",
    "ShieldState",
]
