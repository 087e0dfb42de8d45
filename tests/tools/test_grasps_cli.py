"""``posegrasp grasps generate`` in-process: generate, check, refuse an unknown object."""

from __future__ import annotations

from tools.grasps_cli import main as grasps_main


def test_cli_generates_and_checks(tmp_path, capsys):
    out = tmp_path / "g"
    assert grasps_main(["--objects", "box_a", "--out-dir", str(out), "--quiet"]) == 0
    assert (out / "box_a.npz").is_file() and (out / "box_a.json").is_file()
    assert "box_a" in capsys.readouterr().out
    assert grasps_main(["--objects", "box_a", "--out-dir", str(out), "--check"]) == 0
    assert grasps_main(["--objects", "cyl_a", "--out-dir", str(out), "--check"]) == 1  # never generated
    assert grasps_main(["--objects", "no_such_object", "--out-dir", str(out), "--quiet"]) == 2
    assert "unknown object model" in capsys.readouterr().err
