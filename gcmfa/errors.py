"""The one exception type for bad user input.

Library code raises :class:`InputError` (a ``ValueError``) with a message that names the file or
argument and what is wrong with it; the command line prints that message as one line and exits
with status 2. Anything else that escapes is a bug and keeps its traceback.
"""


class InputError(ValueError):
    """Bad input: an unreadable, truncated or malformed file, a wrong shape, NaN or inf values."""
