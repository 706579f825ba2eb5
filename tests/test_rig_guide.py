"""docs/rig-setup.md runs: every ```bash block line starting with ``pipeline `` is executed, in
order, in a scratch folder laid out like the project, on synthetic footage (a board clip of the
rig's camera, a 5-frame test clip at rest); its ```toml examples parse and load.

Commands go through ``pipeline.cli.main``, as a user's shell would run them.
"""

from __future__ import annotations

import re
import shlex
import shutil

import cv2
import numpy as np
import pytest

from pipeline.common import PROJECT_ROOT

GUIDE = PROJECT_ROOT / "docs" / "rig-setup.md"


def blocks(kind: str) -> list[str]:
    return re.findall(rf"^```{kind}\n(.*?)^```", GUIDE.read_text(), flags=re.S | re.M)


def commands() -> list[list[str]]:
    return [shlex.split(line)[1:] for b in blocks("bash") for line in b.splitlines()
            if line.startswith("pipeline ")]


def _run(argv: list[str]) -> int:
    from pipeline import cli

    return cli.main(argv)


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    """A project-like folder: markers/{board,layout}.toml, videos/board/ (board clip of the rig
    camera), videos/attitude1.mp4 + sidecar (rendered at rest), model/."""
    from pipeline import render
    from pipeline.rig import load_board
    from pipeline.render.board import render_board_clip
    from pipeline.rig import load_camera

    root = tmp_path_factory.mktemp("guide")
    (root / "markers").mkdir()
    for name in ("board.toml", "layout.toml"):
        shutil.copy(PROJECT_ROOT / "markers" / name, root / "markers" / name)
    shutil.copytree(PROJECT_ROOT / "model", root / "model")
    (root / "reports").mkdir()
    rig_camera = load_camera(PROJECT_ROOT / "markers" / "camera.toml")
    render_board_clip(rig_camera, load_board(root / "markers" / "board.toml"), root / "videos" / "board",
                      n_views=16, seed=3, ss=2)
    render.render("attitude1", out_path=root / "videos" / "attitude1.mp4", duration=0.005, progress=False)
    return root, rig_camera


def test_guide_has_the_commands():
    got = [argv[:2] for argv in commands()]
    assert got == [["camera", "calibrate"], ["camera", "locate"], ["layout", "check"]]


@pytest.mark.slow
def test_guide_commands_run(scratch, monkeypatch, capsys):
    from pipeline.rig import load_camera

    root, true = scratch
    monkeypatch.chdir(root)
    for argv in commands():
        assert _run(argv) == 0, argv
    cam = load_camera(root / "markers" / "camera.toml")
    # calibrated from 16 synthetic views, located from the test clip: measured 0.02 % in f,
    # 1.1 mm in the camera centre (7 m away); bounds ~10x: 0.2 % and 10 mm
    assert abs(cam.K[0, 0] / true.K[0, 0] - 1) < 0.002
    def C(c):  # camera centre in the world (m)
        return -cv2.Rodrigues(c.rvec)[0].T @ c.tvec
    assert np.linalg.norm(C(cam) - C(true)) < 0.01
    assert (root / "reports" / "attitude1-layout.png").stat().st_size > 0
    out = capsys.readouterr().out
    assert "layout check: ok" in out


def test_guide_examples_load(tmp_path):
    from pipeline.rig import load_layout, load_sidecar

    toml = blocks("toml")
    assert len(toml) == 2
    layout = tmp_path / "layout.toml"
    layout.write_text(toml[0])
    lay = load_layout(layout)
    assert {m.body for m in lay.markers} == {"base", "link2"} and len(lay.references) == 3
    for sub, name in [("markers", "layout.toml"), ("markers", "camera.toml"), ("model", "manipulator.toml")]:
        (tmp_path / sub).mkdir(exist_ok=True)
        shutil.copy(PROJECT_ROOT / sub / name, tmp_path / sub / name)
    (tmp_path / "videos").mkdir()
    (tmp_path / "videos" / "attitude1.mp4").write_bytes(b"")
    (tmp_path / "videos" / "attitude1.toml").write_text(toml[1])
    sc = load_sidecar(tmp_path / "videos" / "attitude1.toml")  # every path in it must exist
    assert sc.capture_fps == 1000.0 and len(sc.joints) == 7 and sc.attitude == "attitude1"
