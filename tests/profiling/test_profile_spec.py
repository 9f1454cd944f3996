"""The profile TOML has one owner: Profile.to_toml writes what Profile.load and tomllib read back, [measured]
included."""

import tomllib
from dataclasses import replace
from pathlib import Path

import pytest
from linkvla.profiling.profile_spec import Measured, Profile, ProfileError

PROFILES = sorted((Path(__file__).resolve().parents[2] / "profiles").glob("*.toml"))


@pytest.mark.parametrize("path", PROFILES, ids=lambda p: p.stem)
def test_a_shipped_profile_written_again_holds_every_value_of_its_file(path, tmp_path):
    written = Profile.load(path).to_toml(["a comment"])
    assert written.startswith("# a comment\n")
    source, again = tomllib.loads(path.read_text()), tomllib.loads(written)  # tomllib, not Profile, is the oracle

    def leaves(d: dict, at: str = "") -> dict:
        out = {}
        for k, v in d.items():
            out.update(leaves(v, f"{at}{k}.") if isinstance(v, dict) else {f"{at}{k}": v})
        return out

    want, got = leaves(source), leaves(again)
    assert {k: got.get(k) for k in want} == want  # the defaults Profile fills in may come on top
    out = tmp_path / "again.toml"
    out.write_text(written)
    assert Profile.load(out) == Profile.load(path)


def test_measured_numbers_and_awkward_strings_round_trip(tmp_path):
    profile = replace(Profile.load(PROFILES[0]), name='say "tiny"\\n', bundle="bundles/a b", service_deadline_ms=250,
                      measured=Measured(4.5, 7.25))
    out = tmp_path / "p.toml"
    out.write_text(profile.to_toml())
    assert Profile.load(out) == profile
    assert tomllib.loads(out.read_text())["measured"] == {"total_p50_ms": 4.5, "total_p99_ms": 7.25}
    assert Profile.load_measured(out) == Measured(4.5, 7.25)


def test_the_measured_table_alone_is_read_and_a_missing_or_bad_one_is_named(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text('name = "x"\n[measured]\ntotal_p50_ms = 2300.0\ntotal_p99_ms = 2507.0\n')
    assert Profile.load_measured(p) == Measured(2300.0, 2507.0)
    p.write_text('name = "x"\n')
    with pytest.raises(ProfileError, match=r"needs a \[measured\] table"):
        Profile.load_measured(p)
    p.write_text('name = "x"\n[measured]\ntotal_p50_ms = 9.0\ntotal_p99_ms = 3.0\n')
    with pytest.raises(ProfileError, match="total_p50_ms <= total_p99_ms"):
        Profile.load_measured(p)


@pytest.mark.parametrize("path", PROFILES, ids=lambda p: p.stem)
def test_a_shipped_profiles_measured_latency_names_the_cpu_it_was_measured_on(path):
    measured = Profile.load(path).measured
    assert measured is not None and measured.cpu, f"{path.name}: [measured] needs cpu = \"...\" beside its numbers"
