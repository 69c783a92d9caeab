"""graspmatch's exceptions: each subclasses the built-in a caller would catch."""


class GraspmatchError(Exception):
    """Base class of all graspmatch errors."""


class InputError(GraspmatchError, ValueError):
    """An argument has the wrong shape, dtype, value or unit."""


class FileFormatError(GraspmatchError, ValueError):
    """A file cannot be read: unknown format, unreadable, or malformed."""


class TemplateLibraryError(GraspmatchError, ValueError):
    """A template library on disk is malformed or inconsistent."""


class RobotModelError(GraspmatchError, ValueError):
    """A hand or arm description cannot be loaded or is inconsistent."""


class MissingDependencyError(GraspmatchError, ImportError):
    """An optional dependency is not installed; the message names the extra."""


def brief(value, limit: int = 60) -> str:
    """Return a short repr of `value` for an error message.

    Parameters
    ----------
    value : object
        Any value: a number, a string, an array, a path.
    limit : int, optional
        The most characters returned (at least 4). Default 60: enough to
        recognise a value on one line of an error message.

    Returns
    -------
    str
        ``repr(value)`` on one line, cut to `limit` characters with ``...``
        at the end when it is longer.
    """
    limit = max(int(limit), 4)
    try:
        text = repr(value)
    except Exception:  # a broken __repr__ (or a too-long int) must not hide the real error
        text = f"<{type(value).__name__}>"
    text = " ".join(text.split())
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return text
