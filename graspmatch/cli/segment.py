"""``graspmatch segment``: the objects and parts of a raw view, each part named by its cluster.

``--json`` prints ``{"support_plane": [a, b, c, d], "objects": [{"id", "indices",
"parts": [{"id", "cluster", "probability", "indices", "obb"}]}]}`` (rows of the
input file; lengths, the plane's ``d`` and the boxes in ``--units``); ``-o``
writes the labelled cloud that ``graspmatch query --part-label`` reads (labels
``object-<id>/<cluster>``, a second part of one cluster ``<cluster>-2``);
``--png`` draws the view coloured by part. An empty result (an empty view, only
the table, objects too small) prints its reason and exits 0.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from graspmatch.cli.args import argument_type
from graspmatch.cli.query import (add_depth_arguments, depth_input, parse_probability,
                                  parse_viewpoint, read_scene)
from graspmatch.data import default_library
from graspmatch.exceptions import InputError
from graspmatch.learn.parts import CLASSIFIER_FILE, PartClassifier, segment
from graspmatch.library.templates import TemplateLibrary
from graspmatch.pointio import unit_scale
from graspmatch.sim.labelled import LabelledCloud
from graspmatch.viz.segment import write_segmentation_png


def add_arguments(parser):
    """Register the options of ``segment``; returns the handler."""
    parser.add_argument("scene", metavar="SCENE", nargs="?", default=None,
                        help="the view: a point file (.xyz/.txt/.npy/.ply/.pcd) or a .npz "
                             "labelled cloud (its labels are not used); omitted with --depth")
    add_depth_arguments(parser)
    parser.add_argument("--viewpoint", metavar="X,Y,Z", default=None,
                        type=argument_type(parse_viewpoint, "--viewpoint"),
                        help="sensor position in --units (default the file's, else the origin)")
    parser.add_argument("--units", default="m", choices=("m", "cm", "mm"),
                        help="length unit of the scene file, and of the JSON's lengths (default m)")
    parser.add_argument("--library", metavar="DIR", default=str(default_library()),
                        help="template library whose part classifier names the parts (default "
                             "the bundled one)")
    parser.add_argument("--min-probability", type=argument_type(parse_probability,
                                                                "--min-probability"),
                        default=0.5, metavar="P",
                        help="parts named with a lower probability are 'unknown' (default 0.5)")
    parser.add_argument("--json", action="store_true", help="print the segmentation as JSON")
    parser.add_argument("-o", "--output", metavar="OUT.npz", default=None,
                        help="write the view labelled by part (the .npz query --part-label reads)")
    parser.add_argument("--png", metavar="OUT", default=None,
                        help="draw the view coloured by part, labelled with cluster and probability")
    return run_segment


def part_label_names(seg) -> list:
    """``object-<id>/<cluster>`` per part in ``seg.parts()`` order; repeats get ``-2``, ``-3``."""
    names = []
    for o, p in seg.parts():
        base = f"object-{o.id}/{p.cluster}"
        name, n = base, 1
        while name in names:
            n += 1
            name = f"{base}-{n}"
        names.append(name)
    return names


def labelled_cloud(points, seg, viewpoint) -> LabelledCloud:
    """The view's finite rows with a label per part (:func:`part_label_names`)."""
    finite = np.isfinite(points).all(axis=1)
    labels = seg.labels(len(points))[finite]
    target = f"object-{seg.objects[0].id}" if seg.objects else ""
    vp = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, np.float64)
    return LabelledCloud(points[finite], labels, tuple(part_label_names(seg)), vp, None, target)


def run_segment(args) -> int:
    depth = depth_input(args)
    if depth is not None:
        points, viewpoint = depth.points, depth.viewpoint
    else:
        points, viewpoint, _ = read_scene(args.scene, args.units, args.viewpoint)
    folder = Path(args.library)
    library = TemplateLibrary.load(folder)
    if not (folder / CLASSIFIER_FILE).is_file():
        raise InputError(f"{folder} has no part classifier ({CLASSIFIER_FILE}); rebuild the library "
                         "with `graspmatch library generate` or `library build`")
    classifier = PartClassifier.load(folder / CLASSIFIER_FILE, library=library)
    seg = segment(points, np.zeros(3) if viewpoint is None else viewpoint, classifier,
                  min_probability=args.min_probability)
    if args.output:
        path = labelled_cloud(points, seg, viewpoint).save(args.output)
        print(f"labelled cloud: {path}", file=sys.stderr)
    if args.png:
        print(f"picture: {write_segmentation_png(points, seg, args.png, viewpoint)}",
              file=sys.stderr)
    if args.json:
        json.dump(seg.to_dict(args.units), sys.stdout)
        print()
        return 0
    if not seg.objects:
        print(f"no objects: {seg.reason}")
        return 0
    plane = seg.support_plane
    print(f"support plane: {plane[0]:+.3f} x {plane[1]:+.3f} y {plane[2]:+.3f} z "
          f"{plane[3] / unit_scale(args.units):+.4f} = 0 ({args.units})")
    for o in seg.objects:
        print(f"object {o.id}: {len(o.indices)} points")
        for p in o.parts:
            e = p.obb.extents / unit_scale(args.units)
            print(f"  part {p.id}: {p.cluster:<8} p={p.probability:.2f} {len(p.indices):>6} points, "
                  f"box {e[0]:.3g} x {e[1]:.3g} x {e[2]:.3g} {args.units}")
    s = seg.seconds
    print(f"time: {s['total']:.2f} s (geometry {s['geometry']:.2f}, classifier {s['classify']:.2f})")
    return 0
