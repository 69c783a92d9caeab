"""A resident server against a process per query: ``graspmatch bench serve``.

The same full-library query on the bundled demo scene (no part given: the view
is segmented and every part whose cluster has templates is queried) is asked
of ``graspmatch serve`` over HTTP and of ``graspmatch query --json``, one new
process per request. :func:`run_serve_bench` measures p50 and p99 latency of
``requests`` sequential requests to the server and of ``cli_requests`` CLI
runs (fewer: each pays the process start), the throughput of ``clients``
concurrent clients, where the server's time goes (the engine's stages against
the HTTP, parsing and JSON around them), and whether every answer is the one
the CLI gives for the same seed, timings aside. Both sides run as
subprocesses of this one, started the way a user starts them;
:func:`format_serve_table` prints the figures.
"""

from __future__ import annotations

import io
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from urllib.parse import urlencode

import numpy as np

from graspmatch.bench.inputs import check_count
from graspmatch.bench.report import BenchResult, machine_info, progress_bar
from graspmatch.data import default_library, demo_scene
from graspmatch.exceptions import GraspmatchError, InputError
from graspmatch.sim.labelled import LabelledCloud

__all__ = ["SERVE_TARGETS", "STAGES", "format_serve_table", "run_serve_bench",
           "without_timings"]

#: the issue's targets: p50 of a full-library query on the demo scene, and CLI/serve at p50
SERVE_TARGETS = {"p50_s": 0.2, "ratio": 5.0}
#: the engine's stages as QueryResult.seconds names them, in the order they run
STAGES = ("segment", "prepare", "complete", "prescreen", "align", "collision", "closing",
          "refine", "ik")
#: seconds to wait for the server to answer /health, and for one answer
READY_TIMEOUT_S = 600.0
REQUEST_TIMEOUT_S = 600.0


def without_timings(value):
    """A query's JSON without its ``"seconds"`` entries (the only fields two runs may differ in)."""
    if isinstance(value, dict):
        return {k: without_timings(v) for k, v in value.items() if k != "seconds"}
    if isinstance(value, list):
        return [without_timings(v) for v in value]
    return value


def _free_port(host) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _base_text(T_world_base) -> str:
    """``x,y,z,yaw_deg`` of a base pose turned only about z (what ``--base`` takes)."""
    T = np.asarray(T_world_base, np.float64)
    yaw = math.atan2(T[1, 0], T[0, 0])
    c, s = math.cos(yaw), math.sin(yaw)
    if not np.allclose(T[:3, :3], [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-9):
        raise InputError("The demo scene's arm base is tilted; --base takes a yaw about z only")
    xyz = [repr(float(v)) for v in T[:3, 3]]
    return ",".join(xyz + ([repr(math.degrees(yaw))] if yaw else []))


def _percentile(values, q):
    return float(np.percentile(np.asarray(values, np.float64), q)) if len(values) else None


def _stats(latencies) -> dict:
    return {"requests": len(latencies), "p50_s": _percentile(latencies, 50),
            "p99_s": _percentile(latencies, 99), "mean_s": float(np.mean(latencies)),
            "min_s": float(np.min(latencies)), "max_s": float(np.max(latencies))}


class _Server:
    """``graspmatch serve`` in a subprocess on a free loopback port; its log in a file."""

    def __init__(self, argv, host="127.0.0.1"):
        self.port = _free_port(host)
        self.url = f"http://{host}:{self.port}"
        self.log = tempfile.TemporaryFile(mode="w+")
        t0 = time.perf_counter()
        self.process = subprocess.Popen(
            [sys.executable, "-m", "graspmatch", "serve", "--host", host, "--port",
             str(self.port), "--quiet", *argv], stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, stderr=self.log)
        while True:
            try:
                with urllib.request.urlopen(f"{self.url}/health", timeout=5) as r:
                    self.health = json.loads(r.read())
                break
            except (OSError, ValueError):
                if self.process.poll() is not None or time.perf_counter() - t0 > READY_TIMEOUT_S:
                    said = self.tail()
                    self.stop()
                    raise GraspmatchError(f"graspmatch serve did not start: {said}") from None
                time.sleep(0.2)
        self.ready_s = time.perf_counter() - t0

    def tail(self) -> str:
        self.log.seek(0)
        lines = self.log.read().strip().splitlines()
        return " / ".join(lines[-3:]) or "no output"

    def query(self, body, params) -> tuple:
        """(seconds, answer) of one ``POST /query`` of ``.npy`` bytes."""
        request = urllib.request.Request(f"{self.url}/query?{urlencode(params)}", data=body,
                                         headers={"Content-Type": "application/x-npy"})
        t = time.perf_counter()
        try:
            with urllib.request.urlopen(request, timeout=REQUEST_TIMEOUT_S) as r:
                text = r.read()
        except urllib.error.HTTPError as exc:
            raise GraspmatchError(f"POST /query answered {exc.code}: "
                                  f"{exc.read().decode('utf-8', 'replace')[:300]}") from None
        return time.perf_counter() - t, json.loads(text)

    def stop(self) -> tuple:
        """SIGTERM, then (seconds to exit, exit code)."""
        t = time.perf_counter()
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.log.close()
        return time.perf_counter() - t, self.process.returncode


def _cli_query(scene, seed, k, library, hand) -> tuple:
    """(seconds, answer) of one ``graspmatch query SCENE --json`` in a new process."""
    argv = [sys.executable, "-m", "graspmatch", "query", str(scene), "--json", "--k", str(k),
            "--seed", str(seed), "--library", str(library), "--hand", hand]
    t = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True, stdin=subprocess.DEVNULL,
                          timeout=REQUEST_TIMEOUT_S, check=False)
    seconds = time.perf_counter() - t
    if proc.returncode != 0:
        raise GraspmatchError(f"graspmatch query failed ({proc.returncode}): "
                              f"{proc.stderr.strip()[-300:]}")
    return seconds, json.loads(proc.stdout)


def run_serve_bench(requests=100, cli_requests=5, clients=2, concurrent_requests=20, k=5,
                    seed=0, library=None, hand="franka", progress=True) -> BenchResult:
    """Latency and throughput of ``graspmatch serve`` against ``graspmatch query`` per request.

    Request ``i`` (sequential) asks with seed ``seed + i``; CLI run ``j`` with seed
    ``seed + j``, so the first ``cli_requests`` answers of each side are compared.
    The CLI runs are spread evenly among the sequential requests, so that both
    sides meet the same load of a shared machine. Concurrent request ``i`` then
    repeats the sequential seed ``seed + i % requests`` and is compared with that
    answer.

    Parameters
    ----------
    requests : int
        Sequential requests to the server (p50, p99).
    cli_requests : int
        ``graspmatch query`` processes, one after another.
    clients : int
        Concurrent clients of the throughput run.
    concurrent_requests : int
        Requests the concurrent clients send in all.
    k : int
        Grasps per query.
    seed : int
        The first request's seed.
    library : str or Path, optional
        Template library folder (default the bundled one).
    hand : str
        The hand whose templates answer.
    progress : bool
        Progress bars on stderr.

    Returns
    -------
    BenchResult
        ``summary``: ``serve``, ``cli`` and ``concurrent`` latency figures, the ratios,
        ``answers`` (equal counts), ``stages`` (the server's mean seconds per engine
        stage and around the engine), ``server`` (ready and stop seconds, exit code)
        and ``targets``; ``trials``: one record per request.
    """
    t0 = time.perf_counter()
    requests = check_count(requests, "--requests")
    cli_requests = check_count(cli_requests, "--cli-requests")
    clients = check_count(clients, "--clients")
    concurrent_requests = check_count(concurrent_requests, "--concurrent-requests")
    k = check_count(k, "--k")
    library = str(default_library() if library is None else library)
    scene = demo_scene()
    cloud = LabelledCloud.load(scene)
    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(cloud.points, np.float64))
    body = buffer.getvalue()
    viewpoint = ",".join(repr(float(v)) for v in cloud.viewpoint)
    server_argv = ["--library", library, "--hand", hand]
    if cloud.T_world_base is not None:  # the robot's base is the server's; the camera the request's
        server_argv.append(f"--base={_base_text(cloud.T_world_base)}")

    def params(s):
        return {"k": k, "seed": s, "viewpoint": viewpoint}

    # the CLI runs are spread among the server's requests (the server idle meanwhile), so
    # that both sides see the same load of a shared machine
    cli_after = {}  # sequential request -> the CLI runs after it
    for j in range(cli_requests):
        slot = min(requests - 1, (2 * j + 1) * requests // (2 * cli_requests))
        cli_after.setdefault(slot, []).append(j)
    trials, served = [], {}
    server = _Server(server_argv)
    try:
        bar = progress_bar(requests + cli_requests, "serve requests and CLI runs", progress)
        for i in range(requests):
            seconds, answer = server.query(body, params(seed + i))
            served[seed + i] = answer
            trials.append({"phase": "serve", "seed": seed + i, "latency_s": seconds,
                           "engine": answer["seconds"], "grasps": len(answer["grasps"])})
            bar.update(1)
            for j in cli_after.get(i, ()):
                seconds, answer = _cli_query(scene, seed + j, k, library, hand)
                same = served.get(seed + j)
                trials.append({"phase": "cli", "seed": seed + j, "latency_s": seconds,
                               "engine": answer["seconds"], "grasps": len(answer["grasps"]),
                               "equal_to_serve": None if same is None else
                               without_timings(answer) == without_timings(same)})
                bar.update(1)
        bar.close()

        jobs = list(range(concurrent_requests))
        lock = threading.Lock()
        concurrent, errors = [], []

        def client():
            while True:
                with lock:
                    if not jobs or errors:
                        return
                    i = jobs.pop(0)
                s = seed + i % requests
                try:
                    seconds, answer = server.query(body, params(s))
                except Exception as exc:  # reported below, after the other clients stop
                    with lock:
                        errors.append(exc)
                    return
                with lock:
                    concurrent.append({"phase": "concurrent", "seed": s, "latency_s": seconds,
                                       "grasps": len(answer["grasps"]),
                                       "equal_to_serial": without_timings(answer)
                                       == without_timings(served[s])})

        t = time.perf_counter()
        threads = [threading.Thread(target=client, daemon=True) for _ in range(clients)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        concurrent_wall = time.perf_counter() - t
        if errors:
            raise errors[0]
        trials += concurrent
    finally:
        stop_s, exit_code = server.stop()

    serve_t = [t["latency_s"] for t in trials if t["phase"] == "serve"]
    cli_t = [t["latency_s"] for t in trials if t["phase"] == "cli"]
    conc_t = [t["latency_s"] for t in trials if t["phase"] == "concurrent"]
    engine_t = [t["engine"]["total"] for t in trials if t["phase"] == "serve"]
    cli_engine = [t["engine"]["total"] for t in trials if t["phase"] == "cli"]
    serve = dict(_stats(serve_t), engine_p50_s=_percentile(engine_t, 50),
                 overhead_p50_s=_percentile([a - b for a, b in zip(serve_t, engine_t)], 50))
    cli = dict(_stats(cli_t), engine_p50_s=_percentile(cli_engine, 50),
               overhead_p50_s=_percentile(
                   [t["latency_s"] - t["engine"]["total"] for t in trials if t["phase"] == "cli"],
                   50))
    serial_rps = len(serve_t) / float(np.sum(serve_t))
    throughput = len(conc_t) / concurrent_wall
    stages = {s: float(np.mean([t["engine"].get(s, 0.0) for t in trials if t["phase"] == "serve"]))
              for s in STAGES}
    stages["engine_total"] = float(np.mean(engine_t))
    stages["around_engine"] = float(np.mean(serve_t) - np.mean(engine_t))
    compared = [t for t in trials if t["phase"] == "cli" and t["equal_to_serve"] is not None]
    summary = {
        "scene": scene.name, "scene_points": int(len(cloud.points)), "library": library,
        "library_size": server.health.get("library_size", 0), "hand": hand, "k": k,
        "serve": serve, "cli": cli,
        "ratio_p50": cli["p50_s"] / serve["p50_s"], "ratio_p99": cli["p99_s"] / serve["p99_s"],
        "concurrent": dict(_stats(conc_t), clients=clients, wall_s=concurrent_wall,
                           throughput_rps=throughput),
        "serial_throughput_rps": serial_rps, "throughput_ratio": throughput / serial_rps,
        "answers": {"cli_compared": len(compared),
                    "cli_equal": sum(bool(t["equal_to_serve"]) for t in compared),
                    "concurrent_compared": len(conc_t),
                    "concurrent_equal": sum(t["equal_to_serial"] for t in trials
                                            if t["phase"] == "concurrent")},
        "stages": stages,
        "server": {"ready_s": server.ready_s, "stop_s": stop_s, "exit_code": exit_code},
        "targets": {**SERVE_TARGETS,
                    "p50_met": serve["p50_s"] <= SERVE_TARGETS["p50_s"],
                    "ratio_met": cli["p50_s"] / serve["p50_s"] >= SERVE_TARGETS["ratio"]},
    }
    settings = {"requests": requests, "cli_requests": cli_requests, "clients": clients,
                "concurrent_requests": concurrent_requests, "k": k, "seed": seed,
                "library": library, "hand": hand, "server_argv": server_argv,
                "query": "no part: the view segmented, every part with templates queried",
                "body": "application/x-npy, float64 (N, 3); options in the URL",
                "numba_threads_env": os.environ.get("NUMBA_NUM_THREADS")}
    return BenchResult("serve", settings, summary, tuple(trials), format_serve_table(summary),
                       machine_info(), time.perf_counter() - t0)


def format_serve_table(summary) -> str:
    """The serve benchmark as markdown: latency, throughput, where the time goes, targets."""
    s, c, q, a = summary["serve"], summary["cli"], summary["concurrent"], summary["answers"]

    def row(name, f, equal):
        return (f"| {name} | {f['requests']} | {f['p50_s']:.3f} | {f['p99_s']:.3f} | "
                f"{f['mean_s']:.3f} | {f['engine_p50_s']:.3f} | {f['overhead_p50_s']:.3f} | "
                f"{equal} |")

    lines = [
        f"Full-library query ({summary['library_size']} templates, hand {summary['hand']}, "
        f"k {summary['k']}) on {summary['scene']} ({summary['scene_points']} points, "
        "segmented: every part with templates).",
        "",
        "| path | requests | p50 (s) | p99 (s) | mean (s) | engine p50 (s) | "
        "around the engine p50 (s) | answers equal |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
        row("serve (HTTP, resident)", s, "-"),
        row("CLI (a process per query)", c, f"{a['cli_equal']}/{a['cli_compared']} to serve's"),
        f"| ratio CLI/serve | | {summary['ratio_p50']:.2f}x | {summary['ratio_p99']:.2f}x | "
        f"{c['mean_s'] / s['mean_s']:.2f}x | | | |",
        "",
        "| clients | requests | wall (s) | throughput (req/s) | p50 (s) | p99 (s) | "
        "vs serial | answers equal to serial |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
        f"| 1 (sequential) | {s['requests']} | {s['mean_s'] * s['requests']:.1f} | "
        f"{summary['serial_throughput_rps']:.3f} | {s['p50_s']:.3f} | {s['p99_s']:.3f} | 1.00x "
        "| - |",
        f"| {q['clients']} | {q['requests']} | {q['wall_s']:.1f} | {q['throughput_rps']:.3f} | "
        f"{q['p50_s']:.3f} | {q['p99_s']:.3f} | {summary['throughput_ratio']:.2f}x | "
        f"{a['concurrent_equal']}/{a['concurrent_compared']} |",
        "",
        "Where a server request's time goes (mean s): "
        + ", ".join(f"{k} {v:.3f}" for k, v in summary["stages"].items()) + ".",
        f"CLI p99 is over {c['requests']} runs (the CLI side runs fewer requests: each starts "
        "a process).",
        f"Server ready {summary['server']['ready_s']:.1f} s after its start (imports, library, "
        f"template distributions, warm-up query); SIGTERM stopped it in "
        f"{summary['server']['stop_s']:.2f} s, exit code {summary['server']['exit_code']}.",
    ]
    t = summary["targets"]
    lines.append(f"Targets: p50 <= {t['p50_s']} s: {'met' if t['p50_met'] else 'not met'} "
                 f"({s['p50_s']:.3f} s); CLI/serve >= {t['ratio']:g}x: "
                 f"{'met' if t['ratio_met'] else 'not met'} ({summary['ratio_p50']:.2f}x).")
    return "\n".join(lines)
