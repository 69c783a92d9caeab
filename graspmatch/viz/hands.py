"""A hand and its frames: the wrist, the URDF root link and the TCP, for docs/integration.md."""

from __future__ import annotations

import numpy as np

from graspmatch.poses import invert
from graspmatch.viz.figures import cube_view, save_png

__all__ = ["draw_hand_frames"]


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
