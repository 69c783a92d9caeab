"""Writing a matplotlib figure: drawn to a temporary file beside the target, then renamed."""

from __future__ import annotations

from pathlib import Path

__all__ = ["save_png"]


def save_png(plt, fig, path, dpi=110) -> Path:
    """Lay out ``fig``, write it as a PNG at ``path`` (never half-written), close it; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    tmp.replace(path)
    return path
