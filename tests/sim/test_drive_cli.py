"""linkvla-drive end to end on the shipped default (one route), and its refusals."""

import json

import pytest
from linkvla.sim.drive_cli import main, parse_latency


def test_one_route_with_baselines_writes_a_report(tmp_path, capsys):
    out = tmp_path / "drive.json"
    assert main(["--routes", "1", "--latency", "100", "--json", str(out), "--videos", "1",
                 "--video-dir", str(tmp_path / "v")]) == 0
    table = capsys.readouterr().out
    report = json.loads(out.read_text())
    assert set(report["summary"]) == set(report["routes"]) and len(report["summary"]) == 3
    assert "| expert |" in table and "| lane keeping |" in table
    model = next(k for k in report["summary"] if k not in ("expert", "lane keeping"))
    route = report["routes"][model][0]
    assert route["latency_ms_p50"] == 100.0 and route["plans"] > 0 and set(route["infractions"]) == {
        "collision_vehicle", "collision_static", "stop_run", "timeout"}
    assert report["settings"]["latency"] == "100 ms" and report["cpu"]["model"]
    assert (tmp_path / "v").is_dir() and report["videos"] and (tmp_path / "v" / report["videos"][0].split("/")[-1]).stat().st_size > 0


def test_a_profile_gives_its_measured_p50_and_p99(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text('name = "x"\n[measured]\ntotal_p50_ms = 2300.0\ntotal_p99_ms = 2507.0\n')
    lat = parse_latency(str(p))
    assert (lat.kind, lat.p50_ms, lat.p99_ms) == ("profile", 2300.0, 2507.0)
    r = tmp_path / "r.json"
    r.write_text(json.dumps({"phases_ms": {"total": {"p50": 4.5, "p90": 5.0, "p99": 7.0}}}))
    assert parse_latency(str(r)).p99_ms == 7.0


@pytest.mark.parametrize("argv, says", [(["--latency", "soon"], "expected 'measured', milliseconds"),
                                        (["--latency", "-5"], "must be >= 0 ms"),
                                        (["--fault", "camera:1"], "expected KIND:START:SECONDS"),
                                        (["--fault", "rain:1:1"], "KIND is camera or stall"),
                                        (["--routes", "0"], "--routes >= 1")])
def test_bad_flags_exit_2_and_say_what_was_expected(argv, says, capsys):
    assert main(argv) == 2
    assert says in capsys.readouterr().err


def test_a_profile_without_measured_numbers_is_refused(tmp_path, capsys):
    p = tmp_path / "p.toml"
    p.write_text('name = "x"\n')
    assert main(["--latency", str(p)]) == 2
    assert "needs a [measured] table" in capsys.readouterr().err
