"""Writing a matplotlib figure: drawn to a temporary file beside the target, then renamed."""

from __future__ import annotations

from pathlib import Path

__all__ = ["cube_view", "save_png"]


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


def cube_view(ax, centre, half, elev, azim, label="") -> None:
    """A 3-D axis as a cube of half-side ``half`` (metres) about ``centre``, seen from
    (``elev``, ``azim``) degrees, its axes named ``<label>x (m)`` and so on."""
    for i, a in enumerate("xyz"):
        getattr(ax, f"set_{a}lim")(centre[i] - half, centre[i] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=elev, azim=azim)
    for a in "xyz":
        getattr(ax, f"set_{a}label")(f"{label}{a} (m)")
