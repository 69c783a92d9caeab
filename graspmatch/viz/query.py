"""Pictures of a grasp query: a self-contained HTML 3D view and a PNG snapshot.

Both show the scene cloud (grey), the selected part's points (green) and its
oriented box (orange edges), and for each of the top grasps the aligned
template points and the hand in its preshape at the wrist pose, coloured by
rank (best first: red, blue, purple, ...). The HTML page embeds three.js and
the scene (trimesh's viewer), so it opens without a network.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from graspmatch.viz.figures import cube_view, save_png
from graspmatch.viz.segment import draw_segmentation


__all__ = ["RANK_COLOURS", "build_scene", "grasp_markers", "project", "view_camera", "write_html",
           "write_png"]

RANK_COLOURS = np.array([
    [220, 40, 40], [40, 90, 220], [150, 60, 200], [240, 150, 20], [20, 170, 170],
    [120, 120, 40], [200, 60, 140], [90, 90, 90],
], dtype=np.uint8)
SCENE_GREY = np.array([150, 150, 150], dtype=np.uint8)
PART_GREEN = np.array([40, 180, 60], dtype=np.uint8)
BOX_ORANGE = np.array([255, 140, 0], dtype=np.uint8)

def _subsample(points, n, seed=0):
    if len(points) <= n:
        return points
    return points[np.random.default_rng(seed).choice(len(points), n, replace=False)]


def _arrow(start, direction, length, radius, colour):
    """A shaft and a cone along ``direction`` (unit) from ``start``, as one trimesh."""
    import trimesh

    d = np.asarray(direction, float) / np.linalg.norm(direction)
    tip = np.asarray(start, float) + length * d
    shaft = trimesh.creation.cylinder(radius=radius, segment=[start, tip - 0.25 * length * d],
                                      sections=10)
    cone = trimesh.creation.cone(radius=2.5 * radius, height=0.25 * length, sections=12)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, d)
    if np.linalg.norm(axis) < 1e-9:
        R = np.eye(3) if d[2] > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        angle = np.arccos(np.clip(z @ d, -1, 1))
        R = trimesh.transformations.rotation_matrix(angle, axis)[:3, :3]
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = tip - 0.25 * length * d
    cone.apply_transform(T)
    m = trimesh.util.concatenate([shaft, cone])
    m.visual.face_colors = np.append(colour, 255)
    return m


def grasp_markers(g):
    """Per grasp: (name, trimesh) of its approach arrow (blue), closing arrow (orange) and
    TCP frame (x red, y green, z blue; 2 cm), world frame."""
    T = g.T_world_wrist
    tcp = g.T_world_tcp if hasattr(g, "T_world_tcp") else T
    out = [("approach", _arrow(T[:3, 3] - 0.08 * T[:3, 2], T[:3, 2], 0.07, 0.0018,
                               np.array([30, 90, 230]))),
           ("closing", _arrow(tcp[:3, 3], T[:3, 0], 0.05, 0.0015, np.array([255, 140, 0])))]
    for k, c in enumerate(([220, 30, 30], [30, 170, 30], [30, 60, 220])):
        out.append((f"tcp_{'xyz'[k]}", _arrow(tcp[:3, 3], tcp[:3, k], 0.02, 0.0008, np.array(c))))
    return out


def _grasp_geometry(result, engine):
    """Per grasp: (template points in the world (N, 3), hand meshes in the world).

    The hand is drawn by its URDF collision elements (each its convex piece),
    placed at the preshape: the fingers and the palm apart, not one hull.
    """
    import trimesh

    out = []
    pieces = engine.hand.collision_pieces()
    for g in result.grasps:
        t = engine.library[g.template_id]
        pts = np.asarray(t.points_wrist, dtype=np.float64) @ g.T_world_wrist[:3, :3].T \
            + g.T_world_wrist[:3, 3]
        meshes = []
        for (_, v, f), T in zip(pieces, engine.hand.collision_piece_poses(g.q_preshape)):
            m = trimesh.Trimesh(v, f, process=False)
            m.apply_transform(g.T_world_wrist @ T)
            meshes.append(m)
        out.append((pts, meshes))
    return out


def build_scene(result, engine, points_world, part_points=None, max_points=60000):
    """A trimesh.Scene of a query result (world frame, metres).

    Every node of grasp k is named ``grasp<k>_...`` (the HTML view's buttons
    show and hide them by that prefix).
    """
    import trimesh

    scene = trimesh.Scene()
    pts = _subsample(np.asarray(points_world, float), max_points)
    pts = pts[np.isfinite(pts).all(axis=1)]
    scene.add_geometry(trimesh.PointCloud(pts, colors=np.tile(np.append(SCENE_GREY, 255), (len(pts), 1))),
                       geom_name="scene")
    if part_points is not None and len(part_points):
        pp = _subsample(np.asarray(part_points, float), max_points // 3, seed=1)
        scene.add_geometry(trimesh.PointCloud(pp, colors=np.tile(np.append(PART_GREEN, 255), (len(pp), 1))),
                           geom_name="part")
    if result.part_obb is not None:
        for k, edge in enumerate(result.part_obb.edges()):
            seg = trimesh.creation.cylinder(radius=0.0015, segment=edge, sections=6)
            seg.visual.face_colors = np.append(BOX_ORANGE, 255)
            scene.add_geometry(seg, geom_name=f"part_obb_{k}")
    for rank, (tpts, meshes) in enumerate(_grasp_geometry(result, engine)):
        colour = RANK_COLOURS[rank % len(RANK_COLOURS)]
        scene.add_geometry(trimesh.PointCloud(tpts, colors=np.tile(np.append(colour, 255), (len(tpts), 1))),
                           geom_name=f"grasp{rank}_template")
        for j, m in enumerate(meshes):
            m.visual.face_colors = np.append(colour, 90 if rank else 150)
            scene.add_geometry(m, geom_name=f"grasp{rank}_hand{j}")
        for name, m in grasp_markers(result.grasps[rank]):
            scene.add_geometry(m, geom_name=f"grasp{rank}_{name}")
    return scene


def view_camera(result, points_world):
    """The HTML view's camera: (eye, target, up, vertical fov in degrees), world frame.

    It looks at the best grasp's TCP (else the scene's centre) from 45 cm away,
    from above and in front, z up.
    """
    if result.grasps:
        g = result.grasps[0]
        target = (g.T_world_tcp if hasattr(g, "T_world_tcp") else g.T_world_wrist)[:3, 3]
    else:
        p = np.asarray(points_world, float)
        target = np.nanmean(p[np.isfinite(p).all(axis=1)], axis=0)
    eye = target + 0.45 * np.array([0.55, -0.55, 0.63]) / np.linalg.norm([0.55, -0.55, 0.63])
    return eye, target, np.array([0.0, 0.0, 1.0]), 45.0


def project(points, eye, target, up, fov_deg, width, height):
    """Pixel (u, v) of world points in a pinhole camera at ``eye`` looking at ``target``
    (the HTML view's camera: three.js's perspective, vertical ``fov_deg``)."""
    f = np.asarray(target, float) - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    rel = np.atleast_2d(points) - eye
    x, y, z = rel @ r, rel @ u, rel @ f
    k = 0.5 * height / np.tan(np.radians(fov_deg) / 2)
    return np.stack([width / 2 + k * x / z, height / 2 - k * y / z], axis=1)


_VIEW_JS = """
<style>
#gm-legend {position: fixed; top: 8px; left: 8px; background: rgba(255,255,255,0.88);
  font: 12px sans-serif; padding: 6px 8px; border-radius: 4px; max-width: 46%;}
#gm-legend label {display: block; white-space: nowrap;}
#gm-legend .sw {display: inline-block; width: 10px; height: 10px; margin-right: 4px;}
</style>
<div id="gm-legend"><b>graspmatch</b>: grey scene, green part, orange box; per grasp the hand in
its preshape, the approach (blue arrow), the closing direction (orange arrow) and the TCP frame.
__ROWS__</div>
<script>
(function () {
  var GRASPS = __GRASPS__, VIEW = __VIEW__;
  function show(k, on) {
    scene.traverse(function (o) { if (o.name && o.name.indexOf("grasp" + k + "_") === 0) o.visible = on; });
    labels[k].visible = on;
    if (typeof render === "function" && camera) render();
  }
  var labels = GRASPS.map(function (g) {
    var c = document.createElement("canvas"); c.width = 128; c.height = 48;
    var x = c.getContext("2d"); x.font = "bold 30px sans-serif"; x.fillStyle = g.colour;
    x.fillText("#" + (g.rank + 1), 8, 36);
    var s = new THREE.Sprite(new THREE.SpriteMaterial({map: new THREE.CanvasTexture(c), depthTest: false}));
    s.position.set(g.label[0], g.label[1], g.label[2]); s.scale.set(0.04, 0.015, 1);
    scene.add(s); return s;
  });
  window.graspmatchShow = show;
  document.querySelectorAll("#gm-legend input").forEach(function (box) {
    box.addEventListener("change", function () { show(+box.dataset.rank, box.checked); });
  });
  var wait = setInterval(function () {
    if (typeof controls === "undefined" || !controls || !camera) return;
    clearInterval(wait);
    camera.up.set(VIEW.up[0], VIEW.up[1], VIEW.up[2]);
    camera.position.set(VIEW.eye[0], VIEW.eye[1], VIEW.eye[2]);
    camera.fov = VIEW.fov; camera.near = 0.01; camera.far = 50;
    controls.target.set(VIEW.target[0], VIEW.target[1], VIEW.target[2]);
    camera.lookAt(controls.target); camera.updateProjectionMatrix();
    scene.traverse(function (o) {  // the hands translucent, so the part shows through
      if (o.material && o.name && /^grasp[0-9]+_hand/.test(o.name)) {
        o.material.transparent = true; o.material.opacity = 0.4; o.material.depthWrite = false;
      }
    });
    var only = (location.hash.match(/only=([a-z0-9]+)/) || [])[1];
    if (only !== undefined) GRASPS.forEach(function (g) {
      var on = only === String(g.rank);
      show(g.rank, on);
      var box = document.querySelector('#gm-legend input[data-rank="' + g.rank + '"]');
      if (box) box.checked = on;
    });
    render(); document.title = "graspmatch: ready";
  }, 50);
})();
</script>
"""


def write_html(result, engine, points_world, path, part_points=None) -> Path:
    """Write the self-contained HTML view (no external resource); returns the path.

    trimesh's three.js viewer, with a legend: a check box per grasp that shows
    or hides it, its rank, template and score; a rank label beside each hand;
    the camera on the best grasp (:func:`view_camera`). ``#only=K`` in the URL
    shows grasp K alone (``#only=none``: none).
    """
    import json

    from trimesh.viewer.notebook import scene_to_html

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    html = scene_to_html(build_scene(result, engine, points_world, part_points))
    rows, grasps = [], []
    for rank, g in enumerate(result.grasps):
        c = "#%02x%02x%02x" % tuple(RANK_COLOURS[rank % len(RANK_COLOURS)])
        rows.append(f'<label><input type="checkbox" checked data-rank="{rank}">'
                    f'<span class="sw" style="background:{c}"></span>#{rank + 1} '
                    f'{g.template_id} ({g.grasp_type}, S* {g.score:.2f})</label>')
        label = g.T_world_wrist[:3, 3] - 0.03 * g.T_world_wrist[:3, 2]
        grasps.append({"rank": rank, "colour": c, "label": [float(v) for v in label]})
    if not rows:
        rows.append("<div>no feasible grasp</div>")
    eye, target, up, fov = view_camera(result, points_world)
    view = {"eye": eye.tolist(), "target": target.tolist(), "up": up.tolist(), "fov": fov}
    js = (_VIEW_JS.replace("__ROWS__", "\n".join(rows)).replace("__GRASPS__", json.dumps(grasps))
          .replace("__VIEW__", json.dumps(view)))
    html = html.replace("</body>", js + "</body>", 1)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(html)
    tmp.replace(path)
    return path


def write_png(result, engine, points_world, path, part_points=None, max_points=15000,
              title=None, viewpoint=None) -> Path:
    """Write a PNG snapshot (matplotlib, two viewpoints); returns the path.

    When the query segmented the scene (``result.segmentation``), a third
    panel shows the view from ``viewpoint`` coloured by part, each part
    labelled with its cluster and probability (:mod:`graspmatch.viz.segment`).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    focus = part_points if part_points is not None and len(part_points) else points_world
    centre = np.asarray(focus, float).mean(axis=0)
    radius = 0.18
    pts = np.asarray(points_world, float)
    near = pts[np.all(np.abs(pts - centre) < 2.2 * radius, axis=1)]
    near = _subsample(near, max_points)
    geometry = _grasp_geometry(result, engine)
    seg = getattr(result, "segmentation", None)
    panels = 3 if seg is not None else 2
    fig = plt.figure(figsize=(6.5 * panels, 6.5))
    if seg is not None:
        draw_segmentation(fig.add_subplot(1, 3, 3), points_world, seg, viewpoint)
    for col, (elev, azim) in enumerate(((28, -60), (65, 30))):
        ax = fig.add_subplot(1, panels, col + 1, projection="3d")
        ax.scatter(*near.T, s=0.6, c=[SCENE_GREY / 255], depthshade=False)
        if part_points is not None and len(part_points):
            pp = _subsample(np.asarray(part_points, float), max_points // 3, 1)
            ax.scatter(*pp.T, s=1.2, c=[PART_GREEN / 255], depthshade=False, label="part")
        if result.part_obb is not None:
            for edge in result.part_obb.edges():
                ax.plot(*edge.T, color=BOX_ORANGE / 255, lw=1.2)
        for rank, (tpts, meshes) in reversed(list(enumerate(geometry))):
            colour = RANK_COLOURS[rank % len(RANK_COLOURS)] / 255
            ax.scatter(*_subsample(tpts, 800, 2).T, s=1.5, c=[colour], depthshade=False)
            for m in meshes:
                poly = Poly3DCollection(m.vertices[m.faces], alpha=0.35 if rank == 0 else 0.15,
                                        facecolor=colour, edgecolor="none")
                ax.add_collection3d(poly)
            g = result.grasps[rank]
            ax.text(*(g.T_world_wrist[:3, 3]), f"#{rank + 1} {g.score:.2f}", color=colour, fontsize=8)
            T, tcp = g.T_world_wrist, g.T_world_tcp
            start = T[:3, 3] - 0.08 * T[:3, 2]
            ax.quiver(*start, *(0.07 * T[:3, 2]), color=(0.12, 0.35, 0.9), lw=1.5)
            ax.quiver(*tcp[:3, 3], *(0.05 * T[:3, 0]), color=(1.0, 0.55, 0.0), lw=1.5)
            for k, c in enumerate(("r", "g", "b")):
                ax.quiver(*tcp[:3, 3], *(0.02 * tcp[:3, k]), color=c, lw=1.0)
        cube_view(ax, centre, radius, elev, azim)
    n = len(result.grasps)
    fig.suptitle(title or f"{n} grasp(s): hand in preshape at each wrist pose, best in red; "
                 "green: part, orange: part box; blue arrow: approach, orange arrow: closing, "
                 "small axes: the TCP"
                 + ("; right: the parts found, with cluster and probability" if seg is not None
                    else ""), fontsize=10)
    return save_png(plt, fig, path)
