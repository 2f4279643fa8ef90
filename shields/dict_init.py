"""``dict_init``: a frozen dataclass built with one ``__dict__`` update.

A frozen dataclass's generated ``__init__`` stores each field with its own
``object.__setattr__`` call; the records built on every control tick (the shield's
ShieldState, the env's kinematics and tick records) pay that a few dozen times a tick.
``dict_init`` gives such a class an ``__init__`` of the same signature (the same names,
order and defaults) that stores all its fields in one update. Everything else stays the
dataclass's: ``repr``, ``==``, ``hash``, ``dataclasses.replace``, pickling, and
assignment still raises ``FrozenInstanceError``.
"""

from __future__ import annotations

from dataclasses import MISSING, fields, is_dataclass

__all__ = ["dict_init"]


def dict_init(cls: type) -> type:
    """Replace the ``__init__`` of the frozen dataclass ``cls`` (module docstring).

    Raises TypeError for what the one-update form would change: a class that is not a
    frozen dataclass, has slots or a ``__post_init__``, or a field with a default
    factory, ``init=False`` or ``kw_only``."""
    params = getattr(cls, "__dataclass_params__", None)
    if not is_dataclass(cls) or params is None or not params.frozen:
        raise TypeError(f"dict_init needs a frozen dataclass, got {cls!r}")
    if "__slots__" in cls.__dict__ or hasattr(cls, "__post_init__"):
        raise TypeError(f"dict_init cannot keep the slots or __post_init__ of {cls.__name__}")
    fs = fields(cls)
    for f in fs:
        if f.default_factory is not MISSING or not f.init or f.kw_only is True:
            raise TypeError(f"dict_init cannot keep field {f.name!r} of {cls.__name__} "
                            "(a default factory, init=False or kw_only)")
    args = ", ".join(f.name if f.default is MISSING else f"{f.name}=_d_{f.name}"
                     for f in fs)
    items = ", ".join(f"{f.name!r}: {f.name}" for f in fs)
    namespace = {f"_d_{f.name}": f.default for f in fs if f.default is not MISSING}
    exec(f"def __init__(self, {args}):\n    self.__dict__.update({{{items}}})\n", namespace)
    init = namespace["__init__"]
    init.__qualname__, init.__module__ = f"{cls.__qualname__}.__init__", cls.__module__
    init.__annotations__ = dict(cls.__init__.__annotations__)
    init.__doc__ = cls.__init__.__doc__
    cls.__init__ = init
    return cls
