"""shields: the CBF trajectory-scaling safety shield (no simulator import), and
speed-and-separation monitoring (ISO/TS 15066) as a baseline shield (shields.ssm).

    from shields import CBFShield
    env = CBFShield(gym.make("hri_envs/CooperativeTransport-v0"))

    from shields import ParallelCBFShield
    penv = ParallelCBFShield(hri_envs.cooperative_transport_v0.parallel_env())
"""

from shields.errors import IncompatibleEnvError, ShieldConfigError, ShieldError
from shields.filter import SafetyFilter, ShieldReport
from shields.parallel import ParallelCBFShield
from shields.params import CBFParams, ClearanceParams, StopParams
from shields.ssm_filter import SSMFilter
from shields.ssm_params import SSMParams
from shields.ssm_wrappers import ParallelSSMShield, SSMShield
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
    "ParallelSSMShield",
    "SSMFilter",
    "SSMParams",
    "SSMShield",
    "SafetyFilter",
    "ShieldConfigError",
    "ShieldError",
    "ShieldReport",
    "ShieldState",
    "ShieldTimings",
]
