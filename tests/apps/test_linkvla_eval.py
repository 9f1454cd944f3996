"""linkvla-eval through onnxruntime on the committed default model: every number present, and the instruction
following the default model card reports (a regression guard on a small sample)."""

import json

import numpy as np
from linkvla.apps.eval import main
from linkvla.sim.evaluate import table
from linkvla.sim.scene import DREAM_MODES, MODES
from linkvla.sim.seeds import REACTIONS


def test_eval_cli_reports_every_mode_plan_and_the_explanation(bundles, tmp_path, capsys):
    out = tmp_path / "eval.json"
    assert main([str(bundles["float32"]), str(bundles["int8"]), "--per-mode", "8", "--per-hazard", "4", "--explain",
                 "--json", str(out)]) == 0
    text = capsys.readouterr().out
    report = json.loads(out.read_text())
    assert report["per_mode"] == 8 and report["per_hazard"] == 4
    assert report["command"][0] == "linkvla-eval" and report["command"][-2:] == ["--json", str(out)]
    assert report["cpu"]["model"] and report["date"].endswith("+00:00") and report["seconds"] > 0
    assert text.splitlines()[0].startswith("| bundle | plan | faster")
    assert "| mean | stop line | lead car |" in text.splitlines()[0]
    assert text.count("| c2f |") == 2 and text.count("| ar |") == 2
    for name, plans in report["results"].items():
        for plan in ("c2f", "ar"):
            r = plans[plan]
            assert set(r["success"]) == set(DREAM_MODES)
            assert np.isclose(r["mean_success"], np.mean(list(r["success"].values())))
            assert set(r["reaction"]) == set(REACTIONS)
            assert all(v in (0, 25, 50, 75, 100) for v in r["reaction"].values())  # 4 scenes each
            assert len(r["dream_ade_fde"]) == 4 and set(r["ade_fde"]) == set(MODES)
            # the trained default follows most instructions even on this small sample; random weights of the
            # same preset score 35 % (C2F) and 40 % (AR) on 30 scenes per mode
            assert r["mean_success"] > 60, (name, plan, r["success"])
        assert plans["explain"]["mean_accuracy"] > 50
        for mode, called in plans["explain"]["missed"].items():  # every miss is counted once, under its family
            assert sum(called.values()) == round(8 * (1 - plans["explain"]["accuracy"][mode] / 100)), (name, mode)
    assert table(report["results"]).count("\n") == 5


def test_eval_cli_errors(tmp_path, capsys):
    assert main([str(tmp_path / "nowhere")]) == 2
    assert "no bundle directory" in capsys.readouterr().err
    assert main([str(tmp_path), "--per-mode", "0"]) == 2
    assert main([str(tmp_path), "--per-hazard", "-1"]) == 2
    assert main([str(tmp_path), "--per-mode", "50001"]) == 2
    assert "per_mode must be 1 .. 50000" in capsys.readouterr().err
