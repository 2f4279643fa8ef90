"""Exception tree of the shields package."""


class ShieldError(Exception):
    """Root of every error raised by :mod:`shields`."""


class ShieldConfigError(ShieldError, ValueError):
    """A parameter or an input array is invalid (shape, NaN, out of range)."""


class IncompatibleEnvError(ShieldError, TypeError):
    """The wrapped environment does not provide the state the shield needs."""
