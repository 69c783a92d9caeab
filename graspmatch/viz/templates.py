"""Pictures of grasp templates: the patch in its wrist frame, with its contacts, ROI and hand."""

from __future__ import annotations

import numpy as np

from graspmatch.library.templates import Template
from graspmatch.obb import OrientedBox
from graspmatch.robots.hands import load_hand

__all__ = ["save_template_png"]


def save_template_png(template: Template, path, draw_hand=True, dpi=110):
    """Draw a template in its wrist frame: points, contacts, axes, ROI, box and hand.

    Three panels: a 3-D view and the projections on the wrist's x-z
    (closing-approach) and y-z planes. Points are shaded by their wrist z;
    the contact points are red, the wrist axes red (x, closing), green (y)
    and blue (z, approach), the ROI cube dashed grey, the template's box
    orange, and (``draw_hand``) the hand's collision hulls at the
    demonstrated joints light grey.

    Parameters
    ----------
    template : Template
    path : str or Path
        A .png file.
    draw_hand : bool
        Also draw the hand (skipped when the hand cannot be loaded).
    dpi : int
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    t = template
    pts = t.points_wrist.astype(np.float64)
    hulls = []
    if draw_hand:
        try:
            import trimesh

            for _, m in load_hand(t.hand).collision_meshes(t.q_grasp):
                pts_m, _ = trimesh.sample.sample_surface(m, 400, seed=0)
                hulls.append(np.asarray(pts_m))
        except Exception:  # a hand that cannot be loaded here: draw without it
            hulls = []
    roi = OrientedBox(t.roi_centre_wrist, np.eye(3), np.full(3, t.roi_size)).edges()
    box = t.obb_wrist.edges()
    axis_len = 0.04
    axes = [(np.eye(3)[i] * axis_len, c)
            for i, c in enumerate(("tab:red", "tab:green", "tab:blue"))]

    fig = Figure(figsize=(15, 5.2))
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    ax3.scatter(*pts.T, c=pts[:, 2], cmap="viridis", s=2, depthshade=False)
    for v in hulls:
        ax3.scatter(*v.T, color="0.6", s=1, alpha=0.35)
    for a, b in roi:
        ax3.plot(*np.stack([a, b]).T, color="0.5", ls="--", lw=0.7)
    for a, b in box:
        ax3.plot(*np.stack([a, b]).T, color="tab:orange", lw=0.8)
    for v, c in axes:
        ax3.plot([0, v[0]], [0, v[1]], [0, v[2]], color=c, lw=2.5)
    ax3.scatter(*t.contacts_wrist.T, color="red", s=40, depthshade=False, edgecolor="k")
    allp = np.vstack([pts, t.contacts_wrist, np.zeros((1, 3))] + hulls)
    mid = 0.5 * (allp.min(0) + allp.max(0))
    half = 0.5 * float((allp.max(0) - allp.min(0)).max())
    ax3.set_xlim(mid[0] - half, mid[0] + half)
    ax3.set_ylim(mid[1] - half, mid[1] + half)
    ax3.set_zlim(mid[2] - half, mid[2] + half)
    ax3.set_xlabel("x (closing) m")
    ax3.set_ylabel("y m")
    ax3.set_zlabel("z (approach) m")
    ax3.view_init(elev=20, azim=-60)
    ax3.set_title(f"{t.id}\n{t.hand} {t.grasp_type}, {t.cluster_name} cluster, {len(t)} points",
                  fontsize=9)
    for k, (i, j, name) in enumerate(((0, 2, "x (closing)"), (1, 2, "y"))):
        ax = fig.add_subplot(1, 3, 2 + k)
        ax.scatter(pts[:, i], pts[:, j], c=pts[:, 2], cmap="viridis", s=2)
        for v in hulls:
            ax.scatter(v[:, i], v[:, j], color="0.6", s=1, alpha=0.3)
        for a, b in roi:
            ax.plot([a[i], b[i]], [a[j], b[j]], color="0.5", ls="--", lw=0.7)
        for a, b in box:
            ax.plot([a[i], b[i]], [a[j], b[j]], color="tab:orange", lw=0.8)
        for v, c in axes:
            ax.plot([0, v[i]], [0, v[j]], color=c, lw=2.5)
        ax.scatter(t.contacts_wrist[:, i], t.contacts_wrist[:, j], color="red", s=40,
                   edgecolor="k", zorder=5, label="contacts")
        pre = t.T_wrist_pregrasp[:3, 3]
        ax.scatter([pre[i]], [pre[j]], marker="x", color="k", label="pre-grasp origin")
        ax.set_aspect("equal")
        ax.set_xlabel(f"{name} m")
        ax.set_ylabel("z (approach) m")
        ax.grid(alpha=0.3)
        ax.set_title(f"wrist {name.split()[0]}-z projection", fontsize=9)
        if k == 0:
            ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(str(path), dpi=dpi)
