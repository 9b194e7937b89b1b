"""The one exception type the CLI turns into a one-line error and exit code 2."""


class GnnnavError(Exception):
    """User-facing error: the message names the file/field and what was expected."""
