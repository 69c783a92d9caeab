"""``graspmatch serve``: a resident grasp server over HTTP.

``graspmatch query`` pays the process start, the imports, the kernel loading and
the library loading on every call. ``graspmatch serve`` pays them once: it
loads the library, builds every template's distribution
(:meth:`graspmatch.engine.GraspEngine.prepare`) and runs one warm-up query on
the bundled demo scene, then answers on HTTP (127.0.0.1 by default):

- ``POST /query``: the cloud in the body, as ``.npy`` bytes (Content-Type
  ``application/octet-stream`` or ``application/x-npy``; options as URL query
  parameters) or as JSON ``{"points": [[x, y, z], ...], ...options}``. The
  answer is the JSON ``graspmatch query --json`` prints for the same cloud,
  options and seed.
- ``GET /health``: status, uptime, library size, requests served.
- ``GET /library``: the templates (the rows of ``graspmatch library list
  --json``) and the clusters.

A request's options are ``graspmatch query``'s, parsed by its own parser
(:func:`graspmatch.cli.query.add_query_arguments`) and run through its own
code (:func:`~graspmatch.cli.query.build_engine`,
:func:`~graspmatch.cli.query.query_engine`,
:func:`~graspmatch.cli.query.result_json`). The server's ``--library``,
``--hand``, ``--arm``, ``--base``, ``--rank`` and ``--completion`` are the
defaults for requests. A request names no file: options that read or write
one are refused. Bad input is a 400 with ``{"error": "..."}``, never a
traceback. One engine per configuration answers one query at a time (a lock);
waitress's bounded thread pool queues the rest. SIGINT and SIGTERM stop the
server cleanly (exit 0). docs/serve.md has the contract.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import re
import signal
import socket
import sys
import threading
import time
import traceback
from collections import OrderedDict
from pathlib import Path
from urllib.parse import parse_qsl

import numpy as np

from graspmatch import __version__
from graspmatch.cli.args import non_negative_int, positive_int
from graspmatch.cli.query import add_query_arguments, build_engine, query_engine, result_json
from graspmatch.data import demo_scene
from graspmatch.engine import part_rows
from graspmatch.exceptions import GraspmatchError, InputError, MissingDependencyError, brief
from graspmatch.files import load_npy
from graspmatch.obb import OrientedBox
from graspmatch.pointio import unit_scale
from graspmatch.robots.arm import available_arms
from graspmatch.robots.hands import available_hands
from graspmatch.sim.labelled import LabelledCloud

__all__ = ["ENGINE_OPTIONS", "REFUSED_OPTIONS", "REQUEST_OPTIONS", "GraspServer", "GraspService",
           "add_arguments", "json_points", "npy_points", "run_serve"]

#: ``graspmatch query`` options (argparse dests) a request may give, besides the part
REQUEST_OPTIONS = ("k", "seed", "viewpoint", "base", "cluster", "object", "min_probability",
                   "units", "hand", "arm", "rank", "completion", "format", "frame_id")
#: the options a request gives its part by: row numbers or a mask, or a box
PART_OPTIONS = ("part_indices", "part_obb")
#: the server's own options that are defaults for requests (the query's engine options)
ENGINE_OPTIONS = ("library", "hand", "arm", "base", "rank", "completion")
_CLOUD = "send the cloud in the request body (.npy bytes or JSON points)"
#: ``graspmatch query`` options a request may not give, and why
REFUSED_OPTIONS = {
    "scene": f"names a file; requests name no file paths: {_CLOUD}",
    "depth": f"names a file; requests name no file paths: {_CLOUD}",
    "intrinsics": f"names a file; requests name no file paths: {_CLOUD}",
    "camera_pose": f"names a file; requests name no file paths: {_CLOUD}",
    "depth_scale": f"goes with a depth image file; requests name no file paths: {_CLOUD}",
    "part_mask": "names a file; requests name no file paths: give the part as part_indices "
                 "(row numbers or a boolean mask of the cloud's rows) or part_obb (a box)",
    "part_label": "needs a labelled cloud file; a request sends bare points: give the part as "
                  "part_indices (row numbers or a boolean mask) or part_obb (a box)",
    "library": "names a folder; requests name no file paths: the server's library is set "
               "when it starts (graspmatch serve --library DIR)",
    "html": "writes a file; the server writes none (graspmatch query --html draws the result)",
    "png": "writes a file; the server writes none (graspmatch query --png draws the result)",
}
#: Content-Types of a ``.npy`` body, and of a JSON body
NPY_TYPES = ("application/octet-stream", "application/x-npy")
JSON_TYPE = "application/json"
#: engines of other configurations kept besides the server's own (least recently used go)
EXTRA_ENGINES = 3
_STATUS = {200: "200 OK", 400: "400 Bad Request", 404: "404 Not Found",
           405: "405 Method Not Allowed", 415: "415 Unsupported Media Type",
           500: "500 Internal Server Error"}
_PATHS = "POST /query, GET /health, GET /library"


class _HttpError(Exception):
    """A request the server refuses with ``status`` (other than 400) and a message."""

    def __init__(self, status, message, headers=()):
        super().__init__(message)
        self.status = status
        self.headers = tuple(headers)


class _RequestParser(argparse.ArgumentParser):
    """``graspmatch query``'s parser for requests: an error raises InputError, never exits."""

    def error(self, message):
        # "argument --min-probability: expected ..." -> "min_probability: expected ..."
        message = re.sub(r"argument --([a-z-]+)(/[^:]*)?:",
                         lambda m: m.group(1).replace("-", "_") + ":", message)
        raise InputError(message)


def _query_actions(parser) -> dict:
    """dest -> argparse action of ``graspmatch query``'s options, as ``parser`` holds them."""
    return {a.dest: a for a in parser._actions if a.option_strings}


# ----------------------------------------------------------------------------- the cloud


def npy_points(body: bytes) -> np.ndarray:
    """The cloud of a ``.npy`` request body: float64 (N, 3), NaN rows kept.

    The header is checked against the body's length before numpy allocates what
    it claims; pickles, non-numeric dtypes and other shapes are refused.

    Parameters
    ----------
    body : bytes
        An array of numbers of shape (N, 3), world frame, in the request's units.

    Returns
    -------
    ndarray, shape (N, 3)

    Raises
    ------
    InputError
        Saying what came and what was expected.
    """
    f = io.BytesIO(body)
    try:
        version = np.lib.format.read_magic(f)
        read_header = {(1, 0): np.lib.format.read_array_header_1_0,
                       (2, 0): np.lib.format.read_array_header_2_0}.get(version)
        if read_header is None:
            raise ValueError(f"format version {version[0]}.{version[1]}; expected 1.0 or 2.0")
        shape, _, dtype = read_header(f)
    except Exception as exc:  # numpy parses the header with ast: any error there
        raise InputError(f"The body is not a readable .npy array ({brief(str(exc), 120)}); "
                         "send np.save's bytes of an (N, 3) array") from None
    if dtype.hasobject or dtype.kind not in "iuf":
        raise InputError(f"Expected the cloud as an array of real numbers, got dtype "
                         f"{brief(str(dtype))}")
    need = math.prod(shape) * dtype.itemsize
    if len(body) - f.tell() != need:
        raise InputError(f"The .npy header claims shape {brief(shape)} ({need} bytes) but the "
                         f"body holds {len(body) - f.tell()} bytes after it")
    if len(shape) != 2 or shape[1] != 3:
        raise InputError(f"Expected the cloud as an array of shape (N, 3), got shape "
                         f"{brief(shape)}")
    return np.asarray(load_npy(Path("body"), "POST /query", InputError, data=body), np.float64)


def json_points(value) -> np.ndarray:
    """The cloud of a JSON request: ``[[x, y, z], ...]`` -> float64 (N, 3); null is NaN.

    Raises
    ------
    InputError
        For anything but a non-empty list of rows of three numbers (or nulls).
    """
    if not isinstance(value, list) or not value:
        raise InputError(f'Expected "points" as a non-empty list of [x, y, z] rows, got '
                         f"{brief(value)}")
    rows = np.empty(len(value), dtype=object)
    rows[:] = value
    if not all(isinstance(r, list) and len(r) == 3 for r in rows):
        bad = next(r for r in rows if not (isinstance(r, list) and len(r) == 3))
        raise InputError(f'Expected "points" as [x, y, z] rows, got the row {brief(bad)}')
    flat = [v for r in value for v in r]
    kinds = set(map(type, flat)) - {int, float, type(None)}
    if kinds:
        raise InputError(f'Expected "points" to hold numbers (null for a missing return), '
                         f"got {', '.join(sorted(k.__name__ for k in kinds))}")
    try:
        return np.array(flat, dtype=object).astype(np.float64).reshape(-1, 3)
    except OverflowError:
        raise InputError('A number of "points" is beyond the range of 64-bit floats') from None


# ----------------------------------------------------------------------------- the options


def _option_text(name, value) -> str:
    """A request option's JSON value as the word ``graspmatch query`` would get."""
    if isinstance(value, str):
        return value
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return repr(value)
    if (isinstance(value, list) and name in ("viewpoint", "base")
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        return ",".join(repr(v) for v in value)
    raise InputError(f"{name}: expected a number or a string, got {brief(value)}")


def _part_indices(value) -> np.ndarray:
    """``part_indices``: a JSON list of row numbers or of booleans, or ``"3,4,5"`` text."""
    if isinstance(value, str):
        try:
            return np.array([int(w) for w in value.replace(",", " ").split()], dtype=np.int64)
        except (ValueError, OverflowError):
            raise InputError(f"part_indices: expected row numbers separated by commas, got "
                             f"{brief(value)}; requests name no file paths") from None
    if not isinstance(value, list):
        raise InputError(f"part_indices: expected a list of row numbers or of booleans (a "
                         f"mask), got {brief(value)}")
    kinds = set(map(type, value))
    if kinds == {bool}:
        return np.array(value, dtype=bool)
    if kinds <= {int}:
        try:
            return np.array(value, dtype=np.int64)
        except OverflowError:
            raise InputError("part_indices: a row number is beyond the range of 64-bit "
                             "integers") from None
    raise InputError(f"part_indices: expected row numbers (integers) or a mask (booleans), not "
                     f"a mix, got {', '.join(sorted(k.__name__ for k in kinds))}")


def _part_obb(value, units) -> OrientedBox:
    """``part_obb``: a box ``{"centre", "rotation", "extents"[, "units"]}``, as JSON or its text."""
    if isinstance(value, str):
        try:
            value = json.loads(value)
        except ValueError:
            raise InputError(f"part_obb: expected a box as JSON (centre, rotation, extents), "
                             f"got {brief(value)}; requests name no file paths") from None
    try:
        return OrientedBox.from_dict(value, units=units)
    except GraspmatchError as exc:
        raise InputError(f"part_obb: {exc}") from None


# ----------------------------------------------------------------------------- the service


class GraspService:
    """The grasp server's WSGI application: the prepared engines, a lock and the counters.

    Parameters
    ----------
    defaults : argparse.Namespace
        The server's ``--library``, ``--hand``, ``--arm``, ``--base``, ``--rank`` and
        ``--completion`` (a library folder; the rest are the defaults for requests).
    warm_up : bool
        Run one query on the bundled demo scene now, so that the first request does not
        load the kernels and the heavy libraries.
    log : callable, optional
        Called with one line per request answered (and per error); None logs nothing.
    """

    def __init__(self, defaults, warm_up=True, log=None):
        t0 = time.perf_counter()
        self.log = log
        self.parser = _RequestParser(prog="POST /query", add_help=False, allow_abbrev=False)
        add_query_arguments(self.parser)
        self.parser.set_defaults(**{name: getattr(defaults, name) for name in ENGINE_OPTIONS})
        self._flags = {dest: a.option_strings[-1]
                       for dest, a in _query_actions(self.parser).items()}
        self.library_path = str(defaults.library)
        self.defaults = self.parser.parse_args([])
        self._lock = threading.Lock()  # the engines: one query at a time
        self._counts_lock = threading.Lock()
        self._engines = OrderedDict()
        self.started = time.time()
        self.served = 0
        self.failed = 0
        engine = build_engine(self.defaults, self._T_world_base(self.defaults)).prepare()
        self._engines[self._key(self.defaults)] = engine
        self.library = engine.library
        self.part_classifier = engine.part_classifier
        self.warm_up_s = None
        if warm_up:
            t = time.perf_counter()
            self._warm_up(engine)
            self.warm_up_s = time.perf_counter() - t
        self.ready_s = time.perf_counter() - t0

    # --------------------------------------------------------------- engines
    @staticmethod
    def _T_world_base(args):
        return np.eye(4) if args.base is None else args.base

    @staticmethod
    def _key(args):
        base = None if args.base is None else np.asarray(args.base, np.float64).tobytes()
        return args.hand, args.arm, base, args.rank, args.completion

    def _engine(self, args):
        """The prepared engine of ``args``' configuration (call with the lock held)."""
        key = self._key(args)
        engine = self._engines.get(key)
        if engine is None:
            engine = build_engine(args, self._T_world_base(args), library=self.library,
                                  part_classifier=self.part_classifier).prepare()
            own = next(iter(self._engines))
            while len(self._engines) > EXTRA_ENGINES:  # keep the server's own engine
                self._engines.pop(next(k for k in self._engines if k != own))
            self._engines[key] = engine
        elif key != next(iter(self._engines)):
            self._engines.move_to_end(key)
        return engine

    def _warm_up(self, engine):
        """One query on the demo scene: loads the kernels, Open3D, FCL, Pinocchio, sklearn."""
        cloud = LabelledCloud.load(demo_scene())
        part = None if engine.part_classifier is not None else cloud.part_mask("body")
        try:
            engine.query(cloud.points, part, k=1, seed=0, viewpoint=cloud.viewpoint)
        except GraspmatchError as exc:  # a library that does not fit the demo scene
            self._say(f"warm-up query skipped: {exc}")

    # --------------------------------------------------------------- requests
    def parse(self, options: dict):
        """A request's options -> (args as ``graspmatch query`` parses them, the part).

        Parameters
        ----------
        options : dict
            Option name (``min_probability`` or ``min-probability``) -> JSON value or
            URL text; None leaves an option at its default.

        Returns
        -------
        (argparse.Namespace, OrientedBox or ndarray or None)

        Raises
        ------
        InputError
            An unknown option, one that names a file, a bad value, two parts.
        """
        argv, given, part = [], set(), None
        for key, value in options.items():
            name = str(key).replace("-", "_")
            if name in REFUSED_OPTIONS:
                raise InputError(f"{name} {REFUSED_OPTIONS[name]}")
            if name == "json" or value is None:  # the answer is JSON anyway
                continue
            if name in PART_OPTIONS:
                if part is not None:
                    raise InputError("Give the part once: part_indices or part_obb")
                part = (name, value)
            elif name in REQUEST_OPTIONS:
                given.add(name)
                if name == "format" and value == "grasps":  # the JSON's own name for it
                    value = "graspmatch"
                argv.append(f"{self._flags[name]}={_option_text(name, value)}")
            else:
                raise InputError(f"Unknown option {brief(key)}; a request takes "
                                 f"{', '.join(REQUEST_OPTIONS + PART_OPTIONS)} (with points "
                                 "in a JSON body)")
        args = self.parser.parse_args(argv)
        if "hand" in given and args.hand not in available_hands():
            raise InputError(f"hand: expected one of the shipped hands {list(available_hands())}, "
                             f"got {brief(args.hand)}; requests name no file paths (the "
                             "server's --hand sets another)")
        arms = list(available_arms()) + ["none"]
        if "arm" in given and args.arm not in arms:
            raise InputError(f"arm: expected one of the shipped arms {arms}, got "
                             f"{brief(args.arm)}; requests name no file paths (the server's "
                             "--arm sets another)")
        if part is not None:
            name, value = part
            part = _part_obb(value, args.units) if name == "part_obb" else _part_indices(value)
        return args, part

    def query(self, points, options: dict) -> str:
        """Answer one query: the JSON text ``graspmatch query --json`` prints (with its new line).

        Parameters
        ----------
        points : ndarray, shape (N, 3)
            The cloud, world frame, in the request's ``units``; NaN rows allowed.
        options : dict
            The request's options (see :meth:`parse`).

        Returns
        -------
        str
        """
        args, part = self.parse(options)
        scale = unit_scale(args.units)
        points = np.asarray(points, np.float64) * scale
        viewpoint = None if args.viewpoint is None else args.viewpoint * scale
        if isinstance(part, np.ndarray):
            try:  # the CLI checks its --part-indices file the same way
                part_rows(part, np.isfinite(points).all(axis=1))
            except InputError as exc:
                raise InputError(f"part_indices: {exc}") from None
        with self._lock:
            engine = self._engine(args)
            result = query_engine(engine, args, points, part, viewpoint)
        return result_json(result, args) + "\n"

    def health(self) -> dict:
        """``GET /health``: status, uptime, library size, requests served and failed."""
        with self._counts_lock:
            served, failed = self.served, self.failed
        return {"status": "ok", "version": __version__,
                "uptime_s": round(time.time() - self.started, 3),
                "library": self.library_path, "library_size": len(self.library),
                "hand": str(self.defaults.hand), "arm": str(self.defaults.arm),
                "requests_served": served, "requests_failed": failed,
                "busy": self._lock.locked()}

    def library_summary(self) -> dict:
        """``GET /library``: the templates and the clusters.

        The templates as ``graspmatch library list --json`` lists them; per cluster, its
        templates of each hand.
        """
        lib = self.library
        templates = [{"id": t.id, "cluster": t.cluster_name, "cluster_id": t.cluster_id,
                      "grasp_type": t.grasp_type, "hand": t.hand, "points": len(t),
                      "source": {"object": t.source.object, "part": t.source.part,
                                 "demo": t.source.demo}} for t in lib.select()]
        hands = sorted({t.hand for t in lib})
        clusters = [{"id": c.id, "name": c.name, "parts": list(c.parts),
                     "templates": {h: len(lib.select(cluster=c.id, hand=h)) for h in hands}}
                    for c in lib.clusters]
        return {"library": self.library_path, "size": len(lib), "hands": hands,
                "clusters": clusters, "templates": templates}

    # --------------------------------------------------------------- WSGI
    def __call__(self, environ, start_response):
        t0 = time.perf_counter()
        method = environ.get("REQUEST_METHOD", "GET")
        path = environ.get("PATH_INFO", "") or "/"
        status, headers = 200, []
        try:
            body = self._route(method, path, environ)
        except _HttpError as exc:
            status, headers, body = exc.status, list(exc.headers), _error(str(exc))
        except GraspmatchError as exc:  # bad input; a missing extra is the server's fault
            status = 500 if isinstance(exc, MissingDependencyError) else 400
            body = _error(str(exc))
        except Exception as exc:  # a bug: a JSON error for the client, the traceback in the log
            status = 500
            body = _error(f"internal error ({type(exc).__name__}); the server's log has the "
                          "traceback")
            self._say(traceback.format_exc().rstrip())
        if path == "/query":
            with self._counts_lock:
                if status == 200:
                    self.served += 1
                else:
                    self.failed += 1
        self._say(f"{method} {path} {status} {time.perf_counter() - t0:.3f} s")
        data = body.encode("utf-8")
        start_response(_STATUS.get(status, f"{status} Error"),
                       [("Content-Type", "application/json"), ("Content-Length", str(len(data))),
                        *headers])
        return [data]

    def _route(self, method, path, environ) -> str:
        routes = {"/query": "POST", "/health": "GET", "/library": "GET"}
        if path not in routes:
            raise _HttpError(404, f"No such path {brief(path)}; paths: {_PATHS}")
        allowed = routes[path]
        if method != allowed and not (allowed == "GET" and method == "HEAD"):
            raise _HttpError(405, f"{path} takes {allowed}, got {brief(method)}",
                             [("Allow", allowed)])
        if path == "/health":
            return json.dumps(self.health(), indent=1) + "\n"
        if path == "/library":
            return json.dumps(self.library_summary(), indent=1) + "\n"
        points, options = self._request(environ)
        return self.query(points, options)

    def _request(self, environ):
        """(points, options) of a ``POST /query``: its body and its URL query parameters."""
        options = {}
        for key, value in parse_qsl(environ.get("QUERY_STRING", ""), keep_blank_values=True):
            if key in options:
                raise InputError(f"The option {brief(key)} is given twice")
            options[key] = value
        kind = environ.get("CONTENT_TYPE", "").split(";")[0].strip().lower()
        if kind not in NPY_TYPES + (JSON_TYPE,):
            raise _HttpError(415, f"Expected Content-Type {JSON_TYPE} (points and options) or "
                                  f"{' or '.join(NPY_TYPES)} (.npy bytes; options in the URL), "
                                  f"got {brief(kind or None)}")
        try:
            length = int(environ.get("CONTENT_LENGTH") or 0)
        except ValueError:
            raise InputError("Expected a Content-Length of the body in bytes") from None
        body = environ["wsgi.input"].read(length) if length > 0 else b""
        if not body:
            raise InputError("The request has no body; send the cloud (.npy bytes or JSON "
                             "points)")
        if kind in NPY_TYPES:
            return npy_points(body), options
        try:
            doc = json.loads(body)
        except (ValueError, RecursionError) as exc:
            raise InputError(f"The body is not valid JSON ({brief(str(exc), 120)})") from None
        if not isinstance(doc, dict) or "points" not in doc:
            raise InputError('Expected a JSON object {"points": [[x, y, z], ...], ...options}, '
                             f"got {brief(doc)}")
        points = json_points(doc.pop("points"))
        for key, value in doc.items():
            if key in options:
                raise InputError(f"The option {brief(key)} is given twice (body and URL)")
            options[key] = value
        return points, options

    def _say(self, line):
        if self.log is not None:
            self.log(line)


def _error(message) -> str:
    return json.dumps({"error": str(message)}, indent=1) + "\n"


# ----------------------------------------------------------------------------- the server


class GraspServer:
    """A :class:`GraspService` on a waitress HTTP server, listening once built.

    Parameters
    ----------
    service : GraspService
    host : str
        Address to listen on (default the loopback interface only).
    port : int
        0 picks a free port (see :attr:`port`).
    threads : int
        Waitress's worker threads: requests beyond them wait in its queue.
    max_body_bytes : int
        Larger request bodies are refused with 413 from their Content-Length,
        before the body is read.
    """

    def __init__(self, service, host="127.0.0.1", port=0, threads=4, max_body_bytes=64 << 20):
        from waitress.server import create_server

        # one address: waitress listens on every address a name resolves to (localhost:
        # 127.0.0.1 and ::1), and only a server of one socket can be stopped from a thread
        try:
            host = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0][4][0]
        except (OSError, UnicodeError) as exc:
            raise InputError(f"--host {brief(host)}: not an address of this machine "
                             f"({exc})") from None
        self._map = {}
        # waitress refuses a body of max_request_body_size bytes or more: one more byte
        # lets a body of exactly max_body_bytes through
        self._server = create_server(service, map=self._map, host=host, port=port,
                                     threads=threads, max_request_body_size=max_body_bytes + 1,
                                     ident="graspmatch")
        self.host = self._server.effective_host
        self.port = int(self._server.effective_port)
        self._thread = None

    @property
    def url(self) -> str:
        """``http://HOST:PORT``."""
        host = f"[{self.host}]" if ":" in str(self.host) else self.host
        return f"http://{host}:{self.port}"

    def run(self):
        """Serve until :meth:`shutdown`, or until SIGINT or SIGTERM in the main thread.

        Then close every socket and stop the worker threads (:func:`run_serve` installs
        the SIGTERM handler).
        """
        try:
            self._server.run()  # ends on SystemExit or KeyboardInterrupt, or with no socket
        finally:
            self._close_all()
            self._server.task_dispatcher.shutdown()

    def start(self) -> GraspServer:
        """Serve in a background thread; returns self."""
        self._thread = threading.Thread(target=self.run, name="graspmatch-serve", daemon=True)
        self._thread.start()
        return self

    def shutdown(self, timeout=10.0):
        """Stop a server started with :meth:`start` and wait for its thread."""
        if self._thread is None:
            return
        self._server.trigger.pull_trigger(self._close_all)  # runs in the server's own thread
        self._thread.join(timeout)
        self._thread = None

    def _close_all(self):
        self._server.close()  # the listening socket and the loop's trigger
        for channel in list(self._map.values()):
            channel.handle_close()


# ----------------------------------------------------------------------------- the verb


def _port(text) -> int:
    value = non_negative_int(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"expected a port from 0 to 65535, got {text!r}")
    return value


def _megabytes(text) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number of MiB, got {text!r}")
    return value


def add_arguments(parser):
    """Register the options of ``serve``; returns the handler."""
    parser.description = (
        "A resident grasp server: the library and its template distributions are prepared "
        "once, then POST /query answers as `graspmatch query --json` does (docs/serve.md). "
        "The engine options below are the defaults for requests.")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to listen on (default 127.0.0.1: this machine only)")
    parser.add_argument("--port", type=_port, default=8000,
                        help="port to listen on; 0 picks a free one (default 8000)")
    parser.add_argument("--max-body-mb", type=_megabytes, default=64.0, metavar="MB",
                        help="largest request body in MiB; larger ones get 413 before they are "
                             "read (default 64: a 640x480 view as JSON is about 8)")
    parser.add_argument("--threads", type=positive_int, default=4, metavar="N",
                        help="worker threads; one query runs at a time, the others wait "
                             "(default 4)")
    parser.add_argument("--no-warm-up", action="store_true",
                        help="skip the warm-up query on the demo scene (the first request then "
                             "loads the kernels)")
    parser.add_argument("--quiet", action="store_true", help="no line per request on stderr")
    source = argparse.ArgumentParser(add_help=False)
    add_query_arguments(source)
    helps = {"base": "arm base pose in the world for requests that give none: metres, and a "
                     "yaw about z in degrees (default the origin)"}
    for dest, action in _query_actions(source).items():
        if dest in ENGINE_OPTIONS:  # the same options as graspmatch query's
            parser.add_argument(*action.option_strings, dest=dest, type=action.type,
                                default=action.default, choices=action.choices,
                                metavar=action.metavar, help=helps.get(dest, action.help))
    return run_serve


def _stderr(line):
    print(f"graspmatch serve: {line}", file=sys.stderr, flush=True)


def _terminate(signum, frame):
    raise SystemExit(0)  # the server's loop catches it and shuts down


def run_serve(args) -> int:
    """Handler of ``graspmatch serve``: prepare the engine, then serve until SIGINT or SIGTERM."""
    _stderr(f"loading {args.library} for hand {args.hand} (arm {args.arm})")
    service = GraspService(args, warm_up=not args.no_warm_up,
                           log=None if args.quiet else _stderr)
    server = GraspServer(service, args.host, args.port, args.threads,
                         int(args.max_body_mb * (1 << 20)))
    warm = "" if service.warm_up_s is None else f", warm-up query {service.warm_up_s:.1f} s"
    _stderr(f"{len(service.library)} templates ready in {service.ready_s:.1f} s{warm}; "
            f"listening on {server.url} (POST /query, GET /health, GET /library)")
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        server.run()
    finally:
        signal.signal(signal.SIGTERM, previous)
    _stderr(f"stopped after {service.served + service.failed} queries")
    return 0
