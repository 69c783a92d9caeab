"""CLI verbs. Heavy imports stay inside the handlers."""

from __future__ import annotations

from graspmatch.cli import verb


@verb("align", "find the pose of a model in a scene (the counterpart of nuklei pe)")
def _align(parser):
    from graspmatch.cmd_align import add_arguments

    return add_arguments(parser)


@verb("library", "build, generate, list and show grasp-template libraries")
def _library(parser):
    from graspmatch.cmd_library import add_arguments

    return add_arguments(parser)


@verb("haptics", "success prediction from tactile readings: evaluate (leave-one-out), train")
def _haptics(parser):
    from graspmatch.cmd_haptics import add_arguments

    return add_arguments(parser)


@verb("query", "ranked grasps of a part of a scene, from a template library")
def _query(parser):
    from graspmatch.cmd_query import add_arguments

    return add_arguments(parser)


@verb("demo", "the main job on bundled defaults: query a simulated novel object with the bundled library")
def _demo(parser):
    from graspmatch.cmd_query import add_demo_arguments

    return add_demo_arguments(parser)


@verb("prepare", "compile the kernels now (once per install) so the first query is fast")
def _prepare(parser):
    from graspmatch.cmd_query import add_prepare_arguments

    return add_prepare_arguments(parser)


@verb("bench", "the grasp-template experiments: transfer (Table 1), align accuracy, speed")
def _bench(parser):
    from graspmatch.cmd_bench import add_arguments

    return add_arguments(parser)
