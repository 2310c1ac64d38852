"""User-facing errors.

Anything caused by bad input (files, YAML keys, CSV columns, CLI arguments, references) raises
:class:`InputError` with a one-line message that names the file and the key or column and says the
expected form. The CLI turns it into that line on stderr and exit status 2, with no traceback.
"""


class InputError(ValueError):
    """Bad user input; ``str(err)`` is a single line suitable for the terminal."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


def where(source: str | None, key: str | None = None) -> str:
    """Format ``file: key 'a.b'`` prefixes consistently."""
    parts = []
    if source:
        parts.append(str(source))
    if key:
        parts.append(f"key '{key}'")
    return ": ".join(parts)
