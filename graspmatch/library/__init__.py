"""library: demonstrations, grasp templates, and the library format on disk."""

from graspmatch.library.demos import *  # noqa: F401,F403
from graspmatch.library.demos import __all__ as _demos_all
from graspmatch.library.templates import *  # noqa: F401,F403
from graspmatch.library.templates import __all__ as _templates_all

__all__ = [*_demos_all, *_templates_all]
