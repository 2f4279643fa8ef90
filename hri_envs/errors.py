"""Exception tree of the hri_envs package.

Catch :class:`HriEnvsError` for anything this package raises on purpose. The
subclasses also derive from the matching builtin, so ``except ValueError``
keeps working for callers that do not know this package.
"""


class HriEnvsError(Exception):
    """Root of every error raised by :mod:`hri_envs`."""


class ConfigurationError(HriEnvsError, ValueError):
    """A parameter or an input array is invalid (shape, NaN, out of range, no IK solution)."""


class StateError(HriEnvsError, RuntimeError):
    """An operation is not valid in the current state (e.g. step before reset)."""


class HeadlessGuiWarning(UserWarning):
    """The PyBullet GUI was asked for but cannot open (no display, or one is open already):
    the env runs headless (DIRECT) and ``render_mode="human"`` shows nothing."""
