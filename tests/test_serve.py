"""``graspmatch serve`` through a real HTTP client: the answers are the CLI's, bad input a 400.

One server runs in a thread on an ephemeral port for the module (the bundled
library, the demo scene's arm base); the signal tests start ``python -m
graspmatch serve`` as a subprocess. Clients are urllib and http.client.
"""

import http.client
import io
import json
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from urllib.parse import urlencode

import numpy as np
import pytest

from graspmatch.bench.serve import format_serve_table, without_timings
from graspmatch.cli import build_parser, main
from graspmatch.cli.serve import GraspServer, GraspService, json_points, npy_points
from graspmatch.data import default_library, demo_scene
from graspmatch.exceptions import InputError
from graspmatch.library.templates import TemplateLibrary
from graspmatch.sim.labelled import LabelledCloud
from procs import child_env, python_with_sigint

ROOT = Path(__file__).resolve().parents[1]
CLOUD = LabelledCloud.load(demo_scene())
VIEWPOINT = [float(v) for v in CLOUD.viewpoint]
BASE = ",".join(repr(float(v)) for v in CLOUD.T_world_base[:3, 3])  # a translation only


def _cli(*args):
    """``graspmatch ARGS`` in a new process -> its stdout as JSON."""
    proc = subprocess.run([sys.executable, "-m", "graspmatch", *map(str, args)], cwd=ROOT,
                          env=child_env(), capture_output=True, text=True, timeout=300,
                          stdin=subprocess.DEVNULL, check=False)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def _npy(points) -> bytes:
    buf = io.BytesIO()
    np.save(buf, points)
    return buf.getvalue()


NPY_BODY = _npy(CLOUD.points)


@pytest.fixture(scope="module")
def server():
    argv = ["serve", "--port", "0", f"--base={BASE}"]
    service = GraspService(build_parser(argv).parse_args(argv), warm_up=False)
    running = GraspServer(service, port=0).start()
    yield running
    running.shutdown()


def _post(server, body, content_type, **params):
    """(status, Content-Type, JSON) of ``POST /query``."""
    url = f"{server.url}/query" + (f"?{urlencode(params, doseq=True)}" if params else "")
    request = urllib.request.Request(url, data=body, headers={"Content-Type": content_type})
    try:
        with urllib.request.urlopen(request, timeout=300) as r:
            return r.status, r.headers["Content-Type"], json.loads(r.read())
    except urllib.error.HTTPError as exc:
        return exc.code, exc.headers["Content-Type"], json.loads(exc.read())


def _post_npy(server, **params):
    return _post(server, NPY_BODY, "application/octet-stream", **params)


def _post_json(server, doc):
    return _post(server, json.dumps(doc).encode(), "application/json")


def _get(server, path):
    with urllib.request.urlopen(f"{server.url}{path}", timeout=60) as r:
        return r.status, json.loads(r.read())


def _viewpoint_text():
    return ",".join(repr(v) for v in VIEWPOINT)


# ------------------------------------------------------------------ the CLI's answers

#: the two queries the tests ask: the whole scene as .npy bytes (segmented, every part), and
#: the labelled body as a boolean mask in a JSON body, answered in MoveIt's format
ASKS = {
    "npy": lambda server: _post_npy(server, k=2, seed=3, viewpoint=_viewpoint_text()),
    "json": lambda server: _post_json(server, {
        "points": CLOUD.points.tolist(), "part_indices": CLOUD.part_mask("body").tolist(),
        "k": 2, "seed": 4, "viewpoint": VIEWPOINT, "format": "moveit", "frame_id": "table"}),
}


@pytest.fixture(scope="module")
def answers(server):
    """The server's answers to :data:`ASKS`, one after the other."""
    out = {}
    for name, ask in ASKS.items():
        status, kind, answer = ask(server)
        assert status == 200 and kind == "application/json", answer
        out[name] = answer
    return out


def test_npy_query_of_the_whole_scene_is_the_clis_answer(answers):
    answer = answers["npy"]
    assert answer["format"] == "graspmatch.grasps" and answer["grasps"], answer.get("note")
    assert answer["segmentation"] is not None  # no part: the view was segmented
    cli = _cli("query", demo_scene(), "--json", "--k", 2, "--seed", 3)  # a new process
    assert without_timings(answer) == without_timings(cli)


def test_json_query_of_a_part_mask_in_moveit_format_is_the_clis_answer(answers, capsys):
    answer = answers["json"]
    assert isinstance(answer, list) and answer
    assert answer[0]["grasp_pose"]["header"]["frame_id"] == "table"
    assert main(["query", str(demo_scene()), "--part-label", "body", "--k", "2", "--seed",
                 "4", "--format", "moveit", "--frame-id", "table"]) == 0
    assert without_timings(answer) == without_timings(json.loads(capsys.readouterr().out))


def test_concurrent_clients_get_the_serial_answers(server, answers):
    got = {}

    def client(name):
        got[name] = ASKS[name](server)

    threads = [threading.Thread(target=client, args=(name,)) for name in ASKS]
    for t in threads:
        t.start()
    for t in threads:
        t.join(300)
    for name, want in answers.items():
        assert name in got and got[name][0] == 200
        assert without_timings(got[name][2]) == without_timings(want)
    assert _get(server, "/health")[1]["requests_served"] >= 2 * len(ASKS)


# ------------------------------------------------------------------ refused input


def _npy_of(obj):
    buf = io.BytesIO()
    np.save(buf, obj, allow_pickle=True)
    return buf.getvalue()


@pytest.mark.parametrize("params, needle", [
    ({"k": 0}, "k: expected an integer >= 1"),
    ({"seed": -1}, "seed: expected a seed"),
    ({"viewpoint": "1,2"}, "viewpoint: expects x,y,z"),
    ({"rank": "best"}, "rank: invalid choice"),
    ({"min_probability": 2}, "min_probability: expects a probability"),
    ({"scene": "/etc/hosts"}, "requests name no file paths"),
    ({"library": "/tmp"}, "requests name no file paths"),
    ({"depth": "d.png"}, "requests name no file paths"),
    ({"part_mask": "m.png"}, "requests name no file paths"),
    ({"part_label": "body"}, "needs a labelled cloud file"),
    ({"part_indices": "part.txt"}, "requests name no file paths"),
    ({"part_obb": "box.json"}, "requests name no file paths"),
    ({"html": "out.html"}, "writes a file"),
    ({"hand": "my_hand.json"}, "requests name no file paths"),
    ({"arm": "/tmp/arm.json"}, "requests name no file paths"),
    ({"colour": "red"}, "Unknown option 'colour'"),
    ({"part_indices": f"0,1,{len(CLOUD.points)}"}, "part_indices: Part indices must be row"),
    ({"object": 0, "part_indices": "0,1,2"}, "--object picks an object"),
])
def test_bad_options_are_400_with_a_json_error(server, params, needle):
    status, kind, answer = _post_npy(server, **params)
    assert status == 400 and kind == "application/json"
    assert set(answer) == {"error"} and needle in answer["error"], answer


NPY, JSON = "application/x-npy", "application/json"


@pytest.mark.parametrize("body, content_type, params, needle", [
    (b"\x93NUMPY garbage", NPY, {}, "not a readable .npy array"),
    (_npy(np.zeros((20, 2))), NPY, {}, "shape (N, 3)"),
    (_npy(np.zeros((20, 3)))[:-8], NPY, {}, "body holds"),
    (_npy_of(np.array([{"a": 1}] * 3, dtype=object)), NPY, {}, "real numbers"),
    (_npy(np.zeros((5, 3))), NPY, {"part_indices": "0,1,2"}, "need at least 10"),
    (NPY_BODY, NPY, {"k": [1, 2]}, "'k' is given twice"),
    (b"{not json", JSON, {}, "not valid JSON"),
    (b"[1, 2, 3]", JSON, {}, "Expected a JSON object"),
    (b'{"points": [[0, 0, 0], [1, 2]]}', JSON, {}, "[x, y, z] rows"),
    (b'{"points": [[0, 0, "1"]]}', JSON, {}, "str"),
    (b'{"points": [[0, 0, 0]], "k": true}', JSON, {}, "k: expected a number"),
    (b'{"points": [[0, 0, 0]], "k": 1}', JSON, {"k": 2}, "given twice (body and URL)"),
    (b'{"points": [[0, 0, 0]], "part_indices": [0, true]}', JSON, {}, "not a mix"),
    (b'{"points": [[0, 0, 0]], "part_obb": {"centre": [0, 0]}}', JSON, {}, "part_obb: "),
    (b"", JSON, {}, "no body"),
])
def test_bad_bodies_are_400_with_a_json_error(server, body, content_type, params, needle):
    status, _, answer = _post(server, body, content_type, **params)
    assert status == 400 and needle in answer["error"], answer


def test_other_content_types_paths_and_methods(server):
    assert _post(server, b"x", "text/plain")[0] == 415
    for path, method, want in (("/nothing", "GET", 404), ("/query", "GET", 405),
                               ("/health", "POST", 405)):
        conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
        conn.request(method, path, body=b"{}" if method == "POST" else None)
        r = conn.getresponse()
        assert r.status == want and "error" in json.loads(r.read())
        conn.close()


def test_a_body_over_the_limit_is_413_before_it_is_sent(server):
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=10)
    conn.putrequest("POST", "/query")
    conn.putheader("Content-Type", "application/x-npy")
    conn.putheader("Content-Length", str(64 * 2**20 + 1))
    conn.endheaders()  # the headers only: the answer must not wait for the body
    t = time.perf_counter()
    r = conn.getresponse()
    assert r.status == 413 and time.perf_counter() - t < 10
    conn.close()


def test_point_readers_refuse_what_they_cannot_take():
    assert npy_points(_npy(np.arange(9, dtype=np.int32).reshape(3, 3))).dtype == np.float64
    with pytest.raises(InputError, match="claims shape"):
        npy_points(_npy(np.zeros((4, 3)))[:-1])
    pts = json_points([[0, 1, 2.5], [None, 0, 0]])
    assert pts.shape == (2, 3) and np.isnan(pts[1, 0])
    with pytest.raises(InputError, match="bool"):
        json_points([[True, 0, 0]])


# ------------------------------------------------------------------ health and library


def test_health_and_library(server, capsys):
    status, health = _get(server, "/health")
    assert status == 200 and health["status"] == "ok"
    library = TemplateLibrary.load(default_library())
    assert health["library_size"] == len(library) and health["uptime_s"] >= 0
    assert isinstance(health["requests_served"], int) and health["hand"] == "franka"
    status, lib = _get(server, "/library")
    assert main(["library", "list", "--json"]) == 0
    assert lib["templates"] == json.loads(capsys.readouterr().out)
    assert {c["name"] for c in lib["clusters"]} >= {"body", "handle"}
    assert sum(c["templates"]["franka"] for c in lib["clusters"]) == \
        len(library.select(hand="franka"))


# ------------------------------------------------------------------ shutdown


def _free(port) -> bool:
    """Whether a new server could listen on ``port`` (as servers do, with SO_REUSEADDR: the
    connections the old one closed may linger in TIME_WAIT, its listening socket may not)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _start_subprocess():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(python_with_sigint("-m", "graspmatch", "serve", "--port", port,
                                               "--no-warm-up", "--quiet"), cwd=ROOT, env=child_env(),
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while True:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=5) as r:
                assert json.loads(r.read())["status"] == "ok"
            return proc, port
        except OSError:
            if proc.poll() is not None or time.time() > deadline:
                proc.kill()
                pytest.fail(f"the server did not start: {proc.communicate()[1][-2000:]}")
            time.sleep(0.2)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_the_server_cleanly(signum):
    proc, port = _start_subprocess()
    try:
        t = time.perf_counter()
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert time.perf_counter() - t < 15
    assert "Traceback" not in err and "stopped" in err
    assert _free(port)


def test_sigterm_during_a_query_lets_it_finish_and_exits_0():
    proc, port = _start_subprocess()
    done = {}

    def ask():
        request = urllib.request.Request(
            f"http://127.0.0.1:{port}/query?k=1", data=NPY_BODY,
            headers={"Content-Type": "application/x-npy"})
        try:
            with urllib.request.urlopen(request, timeout=120) as r:
                done["status"] = r.status
        except OSError as exc:  # cut off: the query ran past the shutdown's grace
            done["error"] = exc

    client = threading.Thread(target=ask)
    try:
        client.start()
        deadline = time.time() + 60
        while time.time() < deadline:  # until the query holds the engine
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=5) as r:
                if json.loads(r.read())["busy"]:
                    break
            time.sleep(0.05)
        t = time.perf_counter()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        client.join(120)
    assert proc.returncode == 0, err
    assert time.perf_counter() - t < 20  # waitress gives running requests 5 s
    assert done.get("status") in (200, None) and done
    assert _free(port)


# ------------------------------------------------------------------ the benchmark's table


def test_bench_table_names_the_figures_and_the_targets():
    stats = {"requests": 3, "p50_s": 1.0, "p99_s": 1.2, "mean_s": 1.05, "min_s": 0.9,
             "max_s": 1.2, "engine_p50_s": 0.95, "overhead_p50_s": 0.05}
    summary = {"scene": "demo_scene.npz", "scene_points": 10, "library_size": 178,
               "hand": "franka", "k": 5, "serve": stats,
               "cli": dict(stats, p50_s=4.0, p99_s=4.4, mean_s=4.1, requests=2),
               "ratio_p50": 4.0, "ratio_p99": 3.67,
               "concurrent": dict(stats, clients=2, wall_s=2.0, throughput_rps=1.0),
               "serial_throughput_rps": 0.95, "throughput_ratio": 1.05,
               "answers": {"cli_compared": 2, "cli_equal": 2, "concurrent_compared": 3,
                           "concurrent_equal": 3},
               "stages": {"align": 0.5, "engine_total": 0.95, "around_engine": 0.05},
               "server": {"ready_s": 5.0, "stop_s": 0.3, "exit_code": 0},
               "targets": {"p50_s": 0.2, "ratio": 5.0, "p50_met": False, "ratio_met": False}}
    table = format_serve_table(summary)
    assert "| ratio CLI/serve | | 4.00x |" in table and "2/2 to serve's" in table
    assert "not met (1.000 s)" in table and "exit code 0" in table
    assert without_timings({"a": [{"seconds": 1, "b": 2}], "seconds": {}}) == {"a": [{"b": 2}]}
