"""User-facing errors.

Every mistake a user can make (a missing file, a wrong argument, a corrupt dataset) is raised
as a :class:`PPAError` whose message says which file or argument, what was expected and what
was found. The CLI turns it into one line on stderr and a non-zero exit, never a traceback.
"""

from __future__ import annotations


class PPAError(Exception):
    """A problem with the user's input, reported without a traceback."""


class DatasetError(PPAError):
    """A dataset on disk is missing, corrupt, or of another schema version."""


class PolicyError(PPAError):
    """A policy file cannot be loaded or does not fit the environment."""


class EnvError(PPAError):
    """An environment id is unknown or cannot be built."""
