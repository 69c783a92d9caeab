"""The HTML view in a real browser: offline, not blank, and the hand where the grasp puts it.

Needs Chromium (Debian's ``chromium`` package; ``./dev test`` installs it when it
can). Without it these tests skip and say why.
"""

import re
import shutil
import subprocess

import numpy as np
import pytest

from graspmatch.data import default_library, demo_scene
from graspmatch.engine import GraspEngine
from graspmatch.sim.labelled import LabelledCloud
from graspmatch.viz.query import RANK_COLOURS, project, view_camera, write_html

BROWSER = next((b for b in ("chromium", "chromium-headless-shell", "chromium-browser",
                            "google-chrome") if shutil.which(b)), None)
WIDTH, HEIGHT = 800, 600


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    cloud = LabelledCloud.load(demo_scene())
    engine = GraspEngine(default_library(), "franka")
    result = engine.query(cloud.points, cloud.part_mask("body"), k=3, seed=0,
                          viewpoint=cloud.viewpoint)
    assert result.grasps
    path = write_html(result, engine, cloud.points,
                      tmp_path_factory.mktemp("html") / "view.html",
                      cloud.points[cloud.part_mask("body")])
    return path, result, cloud


def _shot(path, out, fragment=""):
    if BROWSER is None:
        pytest.skip("no Chromium here (apt-get install chromium); ./dev test installs it "
                    "where it can")
    cmd = [BROWSER, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
           "--enable-unsafe-swiftshader", "--disable-gpu-sandbox", "--no-first-run",
           f"--window-size={WIDTH},{HEIGHT}", "--virtual-time-budget=10000",
           # no network: any external resource would fail to load
           "--host-resolver-rules=MAP * ~NOTFOUND", f"--screenshot={out}",
           path.as_uri() + fragment]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if not out.is_file():
        pytest.skip(f"Chromium made no screenshot here: {r.stderr.strip()[-300:]}")
    import matplotlib.image

    return (matplotlib.image.imread(str(out))[:, :, :3] * 255).astype(np.int16)


def test_the_page_loads_no_external_resource(page):
    path, _, _ = page
    html = path.read_text()
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", html, re.I)
    assert not re.search(r"""import\s*\(\s*["']https?:""", html)
    assert not re.search(r"url\(\s*['\"]?https?:", html)
    assert 'data-rank="0"' in html  # the legend's check box of the best grasp


def test_the_screenshot_is_not_blank_and_the_hand_is_where_the_grasp_is(page, tmp_path):
    path, result, cloud = page
    full = _shot(path, tmp_path / "all.png")
    assert full.shape[:2] == (HEIGHT, WIDTH)
    assert full.std() > 20  # not one colour
    best = _shot(path, tmp_path / "best.png", "#only=0")
    none = _shot(path, tmp_path / "none.png", "#only=none")
    diff = np.abs(best - none).sum(axis=2) > 60
    assert diff.sum() > 500, "showing the best grasp changed almost no pixel"
    # where the best grasp's hand must be: its pieces projected by the view's camera
    g = result.grasps[0]
    eye, target, up, fov = view_camera(result, cloud.points)
    tcp = project(g.T_world_tcp[:3, 3], eye, target, up, fov, WIDTH, HEIGHT)[0]
    wrist = project(g.T_world_wrist[:3, 3], eye, target, up, fov, WIDTH, HEIGHT)[0]
    vs, us = np.nonzero(diff)
    assert us.min() - 5 <= tcp[0] <= us.max() + 5 and vs.min() - 5 <= tcp[1] <= vs.max() + 5
    centre = np.array([us.mean(), vs.mean()])
    assert np.linalg.norm(centre - 0.5 * (tcp + wrist)) < 0.25 * WIDTH
    # and the changed pixels carry the best grasp's colour (red), blended over the scene
    red = RANK_COLOURS[0].astype(np.int16)
    reddish = (best[diff][:, 0] > best[diff][:, 2] + 20).mean()
    assert reddish > 0.3, (reddish, red)
