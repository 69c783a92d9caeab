"""CLI verbs. Heavy imports stay inside the handlers."""

from __future__ import annotations

from graspmatch.cli import verb
