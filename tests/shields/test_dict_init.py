"""shields.dict_init: the per-tick records keep their dataclass's behaviour."""

from __future__ import annotations

import dataclasses
import inspect
import pickle
from dataclasses import dataclass, field

import pytest

from hri_envs.clik import ClikTerms
from hri_envs.core import TickRecord
from hri_envs.kinematics import KinematicsResult
from hri_envs.skeleton import HumanState
from hri_envs.ssm_metric import SSMSample
from hri_envs.task import AnalyticPose, Reference
from shields.dict_init import dict_init
from shields.field import FieldEvaluation
from shields.filter_report import ShieldReport
from shields.ssm import Separation
from shields.state import ControlCommand, ShieldState

RECORDS = [ShieldState, ControlCommand, FieldEvaluation, ShieldReport, Separation, SSMSample,
           TickRecord, KinematicsResult, HumanState, ClikTerms, AnalyticPose, Reference]


@pytest.mark.parametrize("cls", RECORDS, ids=lambda c: c.__name__)
def test_the_one_update_init_keeps_the_dataclass(cls) -> None:
    """The same signature (names, order, defaults), the fields in order, replace, ==,
    pickling, and frozenness, as the dataclass __init__ it replaces."""
    fields = dataclasses.fields(cls)
    params = list(inspect.signature(cls).parameters.values())
    assert cls.__init__.__qualname__ == f"{cls.__qualname__}.__init__"
    assert [p.name for p in params] == [f.name for f in fields]
    assert all(p.kind is p.POSITIONAL_OR_KEYWORD for p in params)
    assert [p.default for p in params] == [
        inspect.Parameter.empty if f.default is dataclasses.MISSING else f.default
        for f in fields]
    required = [f.name for f in fields if f.default is dataclasses.MISSING]
    obj = cls(*range(len(required)))
    assert list(vars(obj)) == [f.name for f in fields]
    assert [getattr(obj, f.name) for f in fields] == list(range(len(required))) + [
        f.default for f in fields if f.default is not dataclasses.MISSING]
    assert obj == cls(**{name: k for k, name in enumerate(required)})
    assert dataclasses.replace(obj, **{required[0]: -1}) == cls(-1, *range(1, len(required)))
    assert pickle.loads(pickle.dumps(obj)) == obj
    assert repr(obj).startswith(f"{cls.__name__}({fields[0].name}=0")
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(obj, required[0], 5)
    with pytest.raises(TypeError):
        cls(*range(len(required) - 1))
    with pytest.raises(TypeError):
        cls(*range(len(required)), not_a_field=1)


def test_what_one_update_cannot_keep_is_refused() -> None:
    @dataclass
    class Mutable:
        a: int

    @dataclass(frozen=True)
    class Checked:
        a: int

        def __post_init__(self) -> None:
            pass

    @dataclass(frozen=True)
    class Factory:
        a: list = field(default_factory=list)

    @dataclass(frozen=True, slots=True)
    class Slotted:
        a: int

    @dataclass(frozen=True)
    class Hidden:
        a: int
        b: int = field(default=0, init=False)

    for cls in (Mutable, Checked, Factory, Slotted, Hidden, int):
        with pytest.raises(TypeError, match="dict_init"):
            dict_init(cls)
