"""Errors for bad user input: the CLI prints them as one clear line instead of a traceback."""


class InputError(ValueError):
    """Bad input (a file, a field, an argument); the message names it and says what was expected."""


class UnknownBodyError(InputError, KeyError):
    """A body name that is not in the set."""

    def __str__(self):  # KeyError would repr() the message
        return str(self.args[0]) if self.args else ""
