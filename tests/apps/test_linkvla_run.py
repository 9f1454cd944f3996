"""linkvla-run on files, directories and videos; its outputs and its exit codes."""

import json

import cv2
import numpy as np
import pytest
from linkvla.apps.run import main as run_main
from linkvla.sim.render import road_frame


def _lines(capsys):
    out = capsys.readouterr()
    return [json.loads(line) for line in out.out.splitlines()], out.err


def test_one_image_gives_one_json_line_and_an_overlay(bundles, tmp_path, capsys):
    img = tmp_path / "frame.png"
    cv2.imwrite(str(img), road_frame(0.002))
    code = run_main([str(bundles["int8"]), "--image", str(img), "--speed", "6", "--target", "30,-4",
                     "--instruction", "change to the left lane", "--overlay", str(tmp_path / "ov"),
                     "--json", str(tmp_path / "plans.jsonl")])
    lines, _ = _lines(capsys)
    assert code == 0 and len(lines) == 1
    rec = lines[0]
    assert rec["source"] == "frame.png" and len(rec["path"]) == 20 and len(rec["speed_waypoints"]) == 10
    assert {"desired_speed", "heading", "brake", "lookahead_m"} == set(rec["controls"])
    assert json.loads((tmp_path / "plans.jsonl").read_text()) == rec
    overlay = cv2.imread(str(tmp_path / "ov" / "frame.png"))
    assert overlay.shape == (512, 1024, 3) and not np.array_equal(overlay, road_frame(0.002))


def test_the_target_may_be_both_route_points_as_the_model_was_trained(bundles, tmp_path, capsys):
    from linkvla.runtime import Engine

    img = tmp_path / "frame.png"
    cv2.imwrite(str(img), road_frame(0.002))
    assert run_main([str(bundles["int8"]), "--image", str(img), "--speed", "6", "--target", "20,0.5;36,1.5"]) == 0
    lines, _ = _lines(capsys)
    want = Engine.load(bundles["int8"]).plan(road_frame(0.002), speed=6.0, target=[[20.0, 0.5], [36.0, 1.5]])
    assert lines[0]["tokens"] == want.tokens.tolist()
    one = Engine.load(bundles["int8"]).plan(road_frame(0.002), speed=6.0, target=[[20.0, 0.5]])
    assert one.tokens.tolist() != want.tokens.tolist()  # the second point reaches the prompt
    for bad in ("20,0;36", "20,0;;36,1", "20,0;nan,1"):
        with pytest.raises(SystemExit) as e:
            run_main([str(bundles["int8"]), "--image", str(img), "--target", bad])
        assert e.value.code == 2 and "expected X,Y or X1,Y1;X2,Y2" in capsys.readouterr().err


def test_a_directory_with_a_bad_file_keeps_going_and_reports_it(bundles, tmp_path, capsys):
    d = tmp_path / "frames"
    d.mkdir()
    cv2.imwrite(str(d / "a.jpg"), road_frame(0.0))
    (d / "b.jpg").write_bytes(b"\xff\xd8\xff\xe0 truncated jpeg")
    cv2.imwrite(str(d / "c.png"), road_frame(-0.003))
    code = run_main([str(bundles["int8"]), "--images", str(d), "--command", "turn left", "--plan", "ar"])
    lines, err = _lines(capsys)
    assert code == 1 and [r["source"] for r in lines] == ["a.jpg", "b.jpg", "c.png"]
    assert "cannot decode" in lines[1]["error"] and lines[1]["valid"] is False
    assert lines[0]["plan"] == "ar" and lines[2]["tokens"]
    assert "b.jpg: cannot decode" in err


def test_a_video_gives_a_line_per_frame(bundles, tmp_path, capsys):
    path = tmp_path / "drive.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (1024, 512))
    for c in (0.0, 0.001, 0.002):
        writer.write(road_frame(c))
    writer.release()
    assert run_main([str(bundles["int8"]), "--video", str(path)]) == 0
    lines, err = _lines(capsys)
    assert [r["source"] for r in lines] == ["drive.avi#0", "drive.avi#1", "drive.avi#2"]
    assert "frame 3" in err  # progress


def test_errors_exit_non_zero_with_a_message(bundles, tmp_path, capsys):
    bad = tmp_path / "x.jpg"
    bad.write_text("not an image")
    assert run_main([str(bundles["int8"]), "--image", str(bad)]) == 1
    assert "cannot decode" in capsys.readouterr().err
    assert run_main([str(tmp_path / "no-bundle"), "--image", str(bad)]) == 2
    assert "no bundle directory" in capsys.readouterr().err
    assert run_main([str(bundles["int8"]), "--video", str(tmp_path / "none.mp4")]) == 2
    assert "cannot open video" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        run_main([str(bundles["int8"]), "--image", str(bad), "--target", "north"])
    assert e.value.code == 2 and "expected X,Y or X1,Y1;X2,Y2" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        run_main([str(bundles["int8"]), "--image", str(bad), "--prefill-chunk", "4"])
    assert e.value.code == 2 and "expected 0 (one call) or >= 16 tokens" in capsys.readouterr().err


def test_without_a_bundle_it_plans_on_the_shipped_default_and_exports_nothing(tmp_path, capsys, monkeypatch):
    from linkvla.core.shipped import DEFAULT_BUNDLE_DIR

    monkeypatch.setenv("LINKVLA_CACHE", str(tmp_path / "cache"))
    img = tmp_path / "f.png"
    cv2.imwrite(str(img), road_frame(0.0))
    assert run_main(["--image", str(img)]) == 0
    out = capsys.readouterr()
    assert "exporting" not in out.err and json.loads(out.out)["tokens"]
    assert not (tmp_path / "cache").exists()  # nothing was exported, nothing cached
    from linkvla.runtime.bundle_cache import default_bundle

    assert default_bundle() == DEFAULT_BUNDLE_DIR


@pytest.mark.parametrize("damage, message", [
    (lambda b: (b / "weights.bin").write_bytes((b / "weights.bin").read_bytes()[:-100]), "weights.bin"),
    (lambda b: (b / "bundle.json").write_text((b / "bundle.json").read_text().replace(
        '"weights": "', '"weights": "0')), "make default-bundle"),
])
def test_a_shipped_default_that_fails_its_check_is_refused_with_what_to_do(tmp_path, capsys, monkeypatch, damage,
                                                                          message):
    """A damaged install, or a default retrained without exporting its bundle again: exit 2, not a traceback."""
    import shutil

    from linkvla.core.shipped import DEFAULT_BUNDLE_DIR
    from linkvla.runtime import bundle_cache as cache

    shipped = tmp_path / "default-bundle"
    shutil.copytree(DEFAULT_BUNDLE_DIR, shipped)
    damage(shipped)
    monkeypatch.setattr(cache, "DEFAULT_BUNDLE_DIR", shipped)
    img = tmp_path / "f.png"
    cv2.imwrite(str(img), road_frame(0.0))
    assert run_main(["--image", str(img)]) == 2
    err = capsys.readouterr().err
    assert f"the default bundle shipped with linkvla-edge ({shipped}) fails its check" in err and message in err


@pytest.mark.parametrize("damage, message", [
    (lambda b: (b / "weights.bin").write_bytes((b / "weights.bin").read_bytes()[:-64]), "weights.bin"),
    (lambda b: (b / "decoder.onnx").unlink(), "decoder.onnx"),
])
def test_the_service_with_a_damaged_bundle_exits_2_before_starting_anything(bundles, tmp_path, capsys, damage, message):
    import shutil

    bundle = tmp_path / "b"
    shutil.copytree(bundles["int8"], bundle)
    damage(bundle)
    log = tmp_path / "plans.log"
    assert run_main([str(bundle), "--zenoh", "--listen", "tcp/127.0.0.1:0", "--no-multicast-scouting",
                     "--can-log", str(log)]) == 2
    out = capsys.readouterr()
    assert message in out.err and "serving" not in out.out  # no session, no CAN log: nothing half-started
    assert not log.exists()
