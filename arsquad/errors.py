"""The base of every error a user can fix (a bad file, value or argument): the CLI prints it as
one line and exits 2. Imports nothing, so any layer may use it."""


class UserError(ValueError):
    """An error whose message is one line naming what to fix."""
