"""The one exception type for errors a user can cause (bad map, bad weights, bad answer, missing file).

The CLI turns a :class:`CredError` into one line on stderr and exit status 2; library code raises it with
a message that names the problem and where it is.
"""


class CredError(ValueError):
    """A problem with user input: its message is shown to the user as it is."""
