"""Simulated tactile and kinesthetic readings of a judged grasp.

The simulated world's judge (:mod:`graspmatch.sim.judge`) closes the fingers
on a mesh and reports where they touched; :func:`simulate_reading` turns those
contacts into what the hand's sensing pads and finger encoders would show, a
:class:`graspmatch.learn.haptics.TactileReading` on the pads of the hand's
:func:`graspmatch.learn.haptics.tactile_layout`. Its settings are in
:class:`TactileSimConfig`.

Lengths are in metres, angles in radians, forces in newtons, taxel values in
sensor units (0 to the layout's ``value_max``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from graspmatch.exceptions import InputError
from graspmatch.learn.haptics import PadGrid, TactileLayout, TactileReading, tactile_layout
from graspmatch.poses import as_transform
from graspmatch.robots.hands import load_hand

__all__ = ["TactileSimConfig", "simulate_reading"]


@dataclass(frozen=True)
class TactileSimConfig:
    """Settings of :func:`simulate_reading` (metres, radians, newtons, sensor units).

    grip_force : squeeze of each touching finger (20 N, the judge's grip force per contact).
    gain : sensor units per pascal (0.01: 100 kPa, a firm fingertip press, reads 1000).
    blob_sigma : spread of a contact's pressure around its patch (1.5 mm, about one taxel).
    max_angle : a contact whose normal is further than this from the pad normal is not
        sensed (60 deg; the source's oblique contacts that left the pads silent).
    max_depth : a contact further than this from the pad plane (along its normal) is on
        another face of the link, not on the sensor (4 mm).
    self_contact_gap : two facing pads whose centres are closer than this press each other (2 mm,
        the judge's contact tolerance).
    self_contact_sigma : spread of a fingertip-on-fingertip press (3 mm).
    noise_std : Gaussian taxel noise before clipping to [0, value_max] (15 units).
    joint_noise_std : Gaussian encoder noise on q_final (2e-4, metres or radians).
    """

    grip_force: float = 20.0
    gain: float = 0.01
    blob_sigma: float = 0.0015
    max_angle: float = math.radians(60.0)
    max_depth: float = 0.004
    self_contact_gap: float = 0.002
    self_contact_sigma: float = 0.003
    noise_std: float = 15.0
    joint_noise_std: float = 2e-4


def _segment_distance(p, a, b):
    """Distance of points p (M, 2) to the segment a-b (2,)."""
    ab = b - a
    L2 = float(ab @ ab)
    if L2 < 1e-18:
        return np.linalg.norm(p - a, axis=1)
    t = np.clip((p - a) @ ab / L2, 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def _hull_distance(p, verts):
    """Distance of points p (M, 2) to the convex hull of a few points verts (k, 2); 0 inside."""
    k = len(verts)
    d = np.full(len(p), np.inf)
    if k == 1:
        return np.linalg.norm(p - verts[0], axis=1)
    for i in range(k):
        for j in range(i + 1, k):
            d = np.minimum(d, _segment_distance(p, verts[i], verts[j]))
    # Inside the hull: inside one triangle of three of the points (the hull is their union).
    for i in range(k):
        for j in range(i + 1, k):
            for m in range(j + 1, k):
                a, b, c = verts[i], verts[j], verts[m]
                area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
                if abs(area) < 1e-12:
                    continue
                s1 = ((b[0] - a[0]) * (p[:, 1] - a[1]) - (b[1] - a[1]) * (p[:, 0] - a[0])) * area
                s2 = ((c[0] - b[0]) * (p[:, 1] - b[1]) - (c[1] - b[1]) * (p[:, 0] - b[0])) * area
                s3 = ((a[0] - c[0]) * (p[:, 1] - c[1]) - (a[1] - c[1]) * (p[:, 0] - c[0])) * area
                d[(s1 >= 0) & (s2 >= 0) & (s3 >= 0)] = 0.0
    return d


def _press(grid: PadGrid, patch_pad, force: float, sigma: float, config: TactileSimConfig) -> np.ndarray:
    """Pressure image (sensor units, unclipped) of ``force`` newtons over a patch.

    The patch is the convex hull of the contact points ``patch_pad`` (k, 2)
    (pad frame, metres), blurred by ``sigma``. Its weights are normalised over
    the grid grown to hold the whole blurred patch, so that the part of a
    patch beyond the sensor's edge carries its share of the force unseen.
    """
    patch = np.asarray(patch_pad, dtype=np.float64).reshape(-1, 2)
    half = 0.5 * np.array([grid.rows - 1, grid.cols - 1]) * grid.pitch
    reach = np.maximum(half, np.abs(patch).max(axis=0)) + 3.0 * sigma
    extra = np.ceil((reach - half) / grid.pitch).astype(int)  # taxels added on each side
    r = (np.arange(-extra[0], grid.rows + extra[0]) - (grid.rows - 1) / 2.0) * grid.pitch
    c = (np.arange(-extra[1], grid.cols + extra[1]) - (grid.cols - 1) / 2.0) * grid.pitch
    rr, cc = np.meshgrid(r, c, indexing="ij")
    d = _hull_distance(np.column_stack([rr.ravel(), cc.ravel()]), patch)
    w = np.exp(-0.5 * (d / sigma) ** 2).reshape(rr.shape)
    total = w.sum()
    if total <= 0:
        return np.zeros(grid.shape)
    pressure = force * w / (total * grid.pitch**2)  # Pa
    return config.gain * pressure[extra[0]: extra[0] + grid.rows, extra[1]: extra[1] + grid.cols]


def simulate_reading(verdict, hand, T_world_wrist, grasp_type: str, q_demo, rng,
                     layout: TactileLayout | None = None,
                     config: TactileSimConfig = TactileSimConfig()) -> TactileReading:
    """A tactile and kinesthetic reading of a judged grasp.

    The judge has closed the fingers on the mesh; this turns what it found
    into what the sensors would show:

    - every contact of ``verdict`` on a link with a sensing pad is expressed in
      the pad frame (at ``verdict.q_final``). It is sensed when it lies on the
      pad's face (within ``max_depth`` of the pad plane) and its inward
      normal is within ``max_angle`` of the pad normal; oblique contacts
      leave the pad silent;
    - the sensed contacts of a pad span a patch (the convex hull of their
      projections, blurred by ``blob_sigma``; the part beyond the sensor's
      edge is pressed but not seen) over which the pad's normal force,
      ``grip_force * sum(cos angle) / (contacts of the link)``, spreads as a
      pressure: a small patch (a thin rim, a point) reads strong, a whole face
      reads moderate;
    - two facing pads whose centres meet (``self_contact_gap``), as when a
      pinch closes on nothing, press each other: a blob at the middle of both;
    - Gaussian sensor noise, then clipping to ``[0, value_max]`` (saturation);
    - the measured joints are ``verdict.q_final`` plus encoder noise.

    Parameters
    ----------
    verdict : graspmatch.sim.judge.Verdict
        The judge's answer; ``contact_points`` / ``contact_normals`` (k, 3)
        world frame, ``contact_links`` (k,), ``q_final`` (n,).
    hand : graspmatch.robots.hands.Hand or str
    T_world_wrist : array-like, shape (4, 4)
        The wrist pose the verdict was judged at.
    grasp_type : str
        The grasp type the verdict was judged with (checked against the hand).
    q_demo : array-like, shape (n,)
        Demonstrated finger joint positions, stored in the reading.
    rng : numpy.random.Generator
        Source of the sensor and encoder noise.
    layout : graspmatch.learn.haptics.TactileLayout, optional
        Default :func:`graspmatch.learn.haptics.tactile_layout` of the hand.
    config : TactileSimConfig

    Returns
    -------
    graspmatch.learn.haptics.TactileReading
        One image per pad of the layout, in its order.
    """
    hand = load_hand(hand)
    layout = tactile_layout(hand) if layout is None else layout
    T_world_wrist = as_transform(T_world_wrist, "T_world_wrist")
    if grasp_type not in hand.grasp_types:
        raise InputError(f"Expected a grasp type of {hand.name} among {hand.grasp_types}, got {grasp_type!r}")
    if verdict.q_final is None:
        raise InputError("Expected a verdict with q_final (the judge sets it), got None")
    q_final = np.asarray(verdict.q_final, dtype=np.float64)
    q_demo = np.asarray(q_demo, dtype=np.float64).reshape(-1)
    n = len(hand.joint_names)
    if q_final.shape != (n,) or q_demo.shape != (n,):
        raise InputError(
            f"Expected q_final and q_demo with shape ({n},) for {hand.name}, "
            f"got {q_final.shape} and {q_demo.shape}"
        )
    T_wrist_link = hand.link_poses(q_final)
    T_world_pad = {g.name: T_world_wrist @ T_wrist_link[g.name] @ g.T_link_pad for g in layout.pads}
    pts = np.asarray(verdict.contact_points, dtype=np.float64).reshape(-1, 3)
    nrm = np.asarray(verdict.contact_normals, dtype=np.float64).reshape(-1, 3)
    links = tuple(verdict.contact_links)
    cos_max = math.cos(config.max_angle)
    images = []
    for g in layout.pads:
        img = np.zeros(g.shape)
        T = T_world_pad[g.name]
        on_link = np.array([lk == g.name for lk in links], dtype=bool)
        if on_link.any():
            p_pad = (pts[on_link] - T[:3, 3]) @ T[:3, :3]
            cosang = -(nrm[on_link] @ T[:3, 2])  # outward target normal against the pad normal
            sensed = (np.abs(p_pad[:, 2]) <= config.max_depth) & (cosang >= cos_max)
            if sensed.any():
                force = config.grip_force * float(cosang[sensed].sum()) / int(on_link.sum())
                img += _press(g, p_pad[sensed, :2], force, config.blob_sigma, config)
        images.append(img)
    # Self-contact: facing pads that meet press each other in their middle.
    for i, gi in enumerate(layout.pads):
        for j in range(i + 1, len(layout.pads)):
            gj = layout.pads[j]
            Ti, Tj = T_world_pad[gi.name], T_world_pad[gj.name]
            if (np.linalg.norm(Ti[:3, 3] - Tj[:3, 3]) <= config.self_contact_gap
                    and float(Ti[:3, 2] @ Tj[:3, 2]) <= -cos_max):
                mid = 0.5 * (Ti[:3, 3] + Tj[:3, 3])
                for idx, g, T in ((i, gi, Ti), (j, gj, Tj)):
                    p_pad = (mid - T[:3, 3]) @ T[:3, :3]
                    images[idx] = images[idx] + _press(g, p_pad[None, :2], config.grip_force,
                                                       config.self_contact_sigma, config)
    out = []
    for img in images:
        noisy = img + rng.normal(0.0, config.noise_std, img.shape)
        out.append(np.clip(noisy, 0.0, layout.value_max))
    q_meas = q_final + rng.normal(0.0, config.joint_noise_std, q_final.shape)
    return TactileReading(layout.pad_names, tuple(out), q_meas, q_demo)
