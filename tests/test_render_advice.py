"""What a failed render tells the user to do: the depth-range failure asks for --near/--far, not --resume."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from conftest import write_tiny_scene
from fadiv_cli.cli import cli


@pytest.mark.parametrize("out", ["frames/", "video.mp4"])
def test_depth_range_failure_asks_for_near_far(tmp_path, out):
    scene = write_tiny_scene(tmp_path / "flat", depth_range=None)
    for i in range(3):  # textureless views: no feature survives, so no depth range can be estimated
        cv2.imwrite(str(tmp_path / "flat" / f"v{i}.png"), np.full((32, 48, 3), 128, np.uint8))
    res = CliRunner().invoke(cli, ["render", str(scene), "-n", "3", "-o", f"{tmp_path}/{out}"])
    assert res.exit_code == 1
    assert res.output.strip().splitlines()[-1].startswith("Error: could not estimate the depth range")
    assert "pass --near and --far" in res.output
    assert "--resume" not in res.output
    assert "Traceback" not in res.output
    # and with --near/--far the same scene renders
    ok = CliRunner().invoke(cli, ["render", str(scene), "-n", "2", "--near", "2", "--far", "20",
                                  "-o", f"{tmp_path}/" + ("ok/" if out.endswith("/") else "ok.mp4")])
    assert ok.exit_code == 0, ok.output
