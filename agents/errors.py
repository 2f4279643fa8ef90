"""Exception tree of the agents package.

:class:`AgentsError` is the root; :class:`InputError` (also a ``ValueError``)
is what the command line turns into a one-line message and exit code 2.
"""


class AgentsError(Exception):
    """Root of every error raised by :mod:`agents` on purpose."""


class InputError(AgentsError, ValueError):
    """A user input is invalid: unknown policy, missing model file, unwritable output."""
