"""The one exception type for errors a user can cause (bad map, bad weights, bad answer, missing file).

The CLI turns a :class:`CredError` into one line on stderr and exit status 2; library code raises it with
a message that names the problem and where it is.
"""


class CredError(ValueError):
    """A problem with user input: its message is shown to the user as it is."""


def reason(e: BaseException, limit: int = 200) -> str:
    """An exception as one short line for a :class:`CredError` message: its type and the first ``limit``
    characters of its text, whitespace collapsed."""
    text = " ".join(str(e).split())
    return f"{type(e).__name__}: {text[:limit]}" if text else type(e).__name__
