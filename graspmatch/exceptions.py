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
