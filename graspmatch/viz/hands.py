"""A hand and its frames (the wrist, the URDF root link and the TCP, for docs/integration.md),
and its grasp types at their preshapes (docs/hands.md)."""

from __future__ import annotations

import numpy as np

from graspmatch.poses import invert
from graspmatch.viz.figures import cube_view, save_png

__all__ = ["draw_grasp_types", "draw_hand_frames"]


def _axes(ax, T, name, length, label_dz, colours=("#d62728", "#2ca02c", "#1f77b4")):
    o = T[:3, 3]
    for k, c in enumerate(colours):
        e = o + length * T[:3, k]
        ax.plot(*np.stack([o, e]).T, color=c, lw=2.2)
        ax.text(*e, "xyz"[k], color=c, fontsize=8)
    ax.text(*(o + np.array([0.0, 0.0, label_dz])), name, fontsize=9, ha="center")


def draw_hand_frames(hand, path, grasp_type=None):
    """Draw ``hand`` in its preshape (wrist frame) with the wrist, root-link and TCP axes; a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    grasp_type = grasp_type or hand.grasp_types[-1]
    meshes = hand.collision_meshes(hand.preshape(grasp_type))
    fig = plt.figure(figsize=(11, 5.5))
    T_wrist = np.eye(4)
    frames = (("wrist", T_wrist), (f"link ({hand.root_link})", invert(hand.T_root_wrist)),
              ("TCP", hand.T_wrist_tcp))
    allv = np.vstack([m.vertices for _, m in meshes] + [T[:3, 3][None] for _, T in frames])
    centre, half = allv.mean(axis=0), 0.55 * np.ptp(allv, axis=0).max()
    for col, (elev, azim) in enumerate(((20, -60), (15, -130))):
        ax = fig.add_subplot(1, 2, col + 1, projection="3d")
        for _, m in meshes:
            ax.add_collection3d(Poly3DCollection(m.vertices[m.faces], alpha=0.18,
                                                 facecolor="#888888", edgecolor="none"))
        for k, (name, T) in enumerate(frames):
            _axes(ax, T, name, 0.04, (-0.012, -0.026, 0.012)[k])
        cube_view(ax, centre, half, elev, azim, "wrist ")
    fig.suptitle(f"{hand.name} hand in its {grasp_type} preshape: graspmatch's wrist (+z approach, "
                 f"+x closing), the URDF root link and the TCP; axes x red, y green, z blue",
                 fontsize=10)
    return save_png(plt, fig, path)


_OPPOSITION_COLOURS = ("#d62728", "#1f77b4")  # first and second opposition link
_CONTACT_COLOUR = "#2ca02c"


def _finger(hand, link):
    """The links from ``link`` up to (not including) the root link."""
    chain = []
    while link is not None and link != hand.root_link:
        chain.append(link)
        link = hand.parent_link(link)
    return chain


def _draw_preshape(ax, hand, grasp_type, elev, azim, half):
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    q = hand.preshape(grasp_type)
    a, b = hand.opposition_links(grasp_type)
    others = [link for link in hand.contact_links(grasp_type) if link not in (a, b)]
    style = {}  # link -> (colour, alpha): the opposition links solid, their fingers lighter
    for link in others:
        for up in _finger(hand, link):
            style.setdefault(up, (_CONTACT_COLOUR, 0.3))
        style[link] = (_CONTACT_COLOUR, 0.7)
    for link, colour in zip((a, b), _OPPOSITION_COLOURS):
        for up in _finger(hand, link):
            if up not in (a, b):
                style[up] = (colour, 0.3)
        style[link] = (colour, 0.85)
    for (link, v, f), T in zip(hand.collision_pieces(), hand.collision_piece_poses(q)):
        w = v @ T[:3, :3].T + T[:3, 3]
        colour, alpha = style.get(link, ("#8c8c8c", 0.22))
        ax.add_collection3d(Poly3DCollection(w[f], alpha=alpha, facecolor=colour,
                                             edgecolor="none"))
    pts, nrm = hand.contact_pads(q, grasp_type, links=(a, b))
    ax.plot(*pts.T, color="black", lw=2.0, marker="o", ms=4)
    for p, n, colour in zip(pts, nrm, _OPPOSITION_COLOURS):
        ax.quiver(*p, *(0.02 * n), color=colour, lw=1.5, arrow_length_ratio=0.3)
    if others:
        o_pts, _ = hand.contact_pads(q, grasp_type, links=others)
        ax.scatter(*o_pts.T, color=_CONTACT_COLOUR, s=14, depthshade=False)
    centre = pts.mean(axis=0) - np.array([0.0, 0.0, 0.045])
    cube_view(ax, centre, half, elev, azim, "wrist ")
    ax.tick_params(labelsize=6)
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.label.set_size(7)
    opening = 1000 * hand.opening(q, grasp_type)
    ax.set_title(f"{grasp_type}: {a} (red) to {b} (blue)\nopening {opening:.0f} mm at the preshape",
                 fontsize=8)


def draw_grasp_types(hand, path, grasp_types=None, elev=16, azim=-66, half=0.09):
    """Draw ``hand`` at the preshape of each grasp type, one panel each, as a PNG.

    Each panel shows the collision pieces in the wrist frame: the two
    opposition links in red (first) and blue (second), the other contact links
    in green, the rest in grey; the opposition axis as a black line between
    the two pads, each pad's normal as an arrow; the title names the links and
    the opening (the distance between the pads).

    Parameters
    ----------
    hand : Hand
        The hand (``graspmatch.robots.hands.load_hand``).
    path : str or Path
        The PNG to write.
    grasp_types : sequence of str, optional
        The panels, in order (default the hand's precision grasp types, else
        all its grasp types); three per row.
    elev, azim : float
        The view (degrees, matplotlib's convention).
    half : float
        Half the side of the cube each panel shows, about the pads (metres).

    Returns
    -------
    Path
        The file written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from graspmatch.robots.hands import PRECISION_GRASP_TYPES

    if grasp_types is None:
        grasp_types = [g for g in PRECISION_GRASP_TYPES if g in hand.grasp_types] \
            or list(hand.grasp_types)
    grasp_types = list(grasp_types)
    cols = min(3, len(grasp_types))
    rows = -(-len(grasp_types) // cols)
    fig = plt.figure(figsize=(4.6 * cols, 4.4 * rows))
    for k, gt in enumerate(grasp_types):
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        _draw_preshape(ax, hand, gt, elev, azim, half)
    fig.suptitle(f"{hand.name} hand at the preshape of each grasp type (wrist frame: +z approach, "
                 "+x closing): opposition links red and blue, other contacts green, the "
                 "opposition axis black", fontsize=10)
    return save_png(plt, fig, path, dpi=100)
