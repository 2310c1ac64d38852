"""User-facing errors.

Anything caused by bad input (files, YAML keys, CSV columns, CLI arguments, references) raises
:class:`InputError` with a one-line message that names the file and the key or column and says the
expected form. The CLI turns it into that line on stderr and exit status 2, with no traceback.
It also says which exceptions a flight survives (:data:`FLIGHT_ERRORS`).
"""

from numpy.linalg import LinAlgError


class InputError(ValueError):
    """Bad user input; ``str(err)`` is a single line suitable for the terminal, naming the file
    and the key/column/option and the expected form (the CLI prints it and exits with 2).

    Example::

        try:
            load_params("broken.yaml")
        except InputError as e:
            print(e)   # broken.yaml: key 'mass_kg': expected a number > 0, got -1
    """

    def __init__(self, message: str):
        super().__init__(one_line(message))


def one_line(text) -> str:
    """``text`` on one printable line: runs of whitespace (newlines included) become one space,
    other control characters (say in a file name) are shown escaped."""
    text = " ".join(str(text).split())
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def where(source: str | None, key: str | None = None) -> str:
    """Format ``file: key 'a.b'`` prefixes consistently."""
    parts = []
    if source:
        parts.append(str(source))
    if key:
        parts.append(f"key '{key}'")
    return ": ".join(parts)


# What a flight survives from a controller's step (the NMPC reports a failed solve, the
# supervisor flies its fallback, the run goes on and records it):
# - a solver's numerical failure: ArithmeticError (a division by zero, an overflow, a
#   floating-point trap) and numpy's LinAlgError (a singular or non-finite matrix);
# - a compiled call's error: RuntimeError (CasADi's evaluation errors, a FastFunction call
#   that returns non-zero, a C solver that refuses to run).
# Not in it, on purpose: TypeError, AttributeError, KeyError, IndexError, NameError, a plain
# ValueError (a shape mismatch, a bad tuning: InputError). Those are bugs or bad configuration,
# and they stop the run with their traceback instead of being flown through as failed solves.
FLIGHT_ERRORS = (ArithmeticError, LinAlgError, RuntimeError)

# RuntimeError subclasses that are programming errors: never flown through
_NOT_FLOWN = (NotImplementedError, RecursionError)


def strict() -> bool:
    """``ENERGYMPC_STRICT=1`` (set by the test suite): an exception a controller step survives
    in flight (:data:`FLIGHT_ERRORS`) is re-raised instead of being recorded and flown through."""
    import os

    return os.environ.get("ENERGYMPC_STRICT", "") not in ("", "0")


def exception_record(exc: BaseException) -> str:
    """The traceback text of ``exc`` (one of :data:`FLIGHT_ERRORS`, being handled), for a run's
    events. Re-raises it when :func:`strict` is on, so that a test fails on it instead of
    passing it off as a failed solve; and always when it is a programming error that the
    catch let through (NotImplementedError, RecursionError: RuntimeError subclasses)."""
    import traceback

    if strict() or isinstance(exc, _NOT_FLOWN) or not isinstance(exc, FLIGHT_ERRORS):
        raise exc
    return "".join(traceback.format_exception(exc)).rstrip()
