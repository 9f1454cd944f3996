"""The closed-loop tables and the latency curve of docs/drive.md, rendered from the committed reports.

    .venv/bin/python docs/figures/drive_figures.py            # prints the tables, writes drive-latency.png
    .venv/bin/python docs/figures/drive_figures.py --tables   # the tables only (docs/tables.py puts them in the pages)
    .venv/bin/python docs/figures/drive_figures.py --notebook # the tables of docs/notebook/2026-12-22-closed-loop-recipes.md

Reports: docs/reports/drive/*.json, each written by the linkvla-drive command it records. The curve is DS against
a fixed latency (curve-c2f-int8-*ms.json) with each profile's measured p50 marked, and the paper's Bench2Drive
points beside it (docs/facts.md, "Closed-loop scores"): a different world and a GPU, for the shape only.
"""

from __future__ import annotations

import json
import re
import statistics
import sys
from pathlib import Path

REPORTS = Path(__file__).resolve().parents[1] / "reports" / "drive"
OUT = Path(__file__).with_name("drive-latency.png")
PAPER = {"LinkVLA C2F": (48, 91.01), "LinkVLA AR": (361, 90.66), "SimLingo": (34, 85.07), "Orion": (65, 77.74)}
BASELINES = ("expert", "lane keeping")  # the bounds every report may hold beside the model
MAIN = ("default-c2f-int8", "default-ar-int8", "default-c2f-float32", "default-c2f-int4")


def load(name: str) -> dict:
    return json.loads((REPORTS / f"{name}.json").read_text())


def _row(label: str, s: dict, routes: int) -> str:
    inf = s["infractions_per_route"]
    instr = "-" if s["instruction_success"] is None else f"{s['instruction_success']:.1f}"
    return (f"| {label} | {routes} | **{s['driving_score']:.1f}** | {s['success_rate']:.0f} | {s['route_completion']:.1f} | "
            f"{s['comfort']:.0f} | {s['efficiency']:.0f} | {instr} | "
            f"{inf['collision_vehicle'] + inf['collision_static']:.2f} | {inf['stop_run']:.2f} | {inf['timeout']:.2f} | "
            f"{100 * s['off_road_share']:.1f} | {s['latency_ms_p50']:.1f} |")


HEAD = ("| planner | routes | DS | SR % | RC % | comfort % | efficiency % | instructions % | collisions / route | "
        "stop runs / route | timeouts / route | off road % | latency p50 ms |\n" + "|---" * 13 + "|")


def main_table() -> str:
    """The default's bundles and plans at their measured latency, the baselines of the first run beside them."""
    rows = [HEAD]
    first = load(MAIN[0])
    for name in MAIN:
        r = load(name)
        for planner, s in r["summary"].items():
            if planner in BASELINES and name != MAIN[0]:
                continue
            rows.append(_row(planner, s, s["routes"]))
    rows.append(f"\n{first['cpu']['model']}, {first['date'][:10]}; commands in each report's `command`.")
    return "\n".join(rows)


def _model(report: dict) -> tuple[str, list[dict]]:
    return next((k, v) for k, v in report["routes"].items() if k not in BASELINES)


def _model_summary(report: dict) -> dict:
    """The model's summary of a report (not the baselines')."""
    return next(v for k, v in report["summary"].items() if k not in BASELINES)


def same_routes_table() -> str:
    """Each recipe and plan against int8 C2F on the very routes it drove (their seeds), DS and SR."""
    base = {r["seed"]: r for r in _model(load(MAIN[0]))[1]}
    rows = ["| bundle, plan | routes | DS | int8 C2F on the same routes | difference | SR % | int8 C2F SR % |",
            "|---" * 7 + "|"]
    for name in (*MAIN[1:], "faults-c2f-int8"):
        label, routes = _model(load(name))
        label += ", with faults" if name.startswith("faults") else ""
        mine = [r for r in routes if r["seed"] in base]
        ds = sum(r["driving_score"] for r in mine) / len(mine)
        ds0 = sum(base[r["seed"]]["driving_score"] for r in mine) / len(mine)
        sr = 100 * sum(r["success"] for r in mine) / len(mine)
        sr0 = 100 * sum(base[r["seed"]]["success"] for r in mine) / len(mine)
        rows.append(f"| {label} | {len(mine)} | {ds:.1f} | {ds0:.1f} | {ds - ds0:+.1f} | {sr:.0f} | {sr0:.0f} |")
    return "\n".join(rows)


def curve() -> list[tuple[float, dict]]:
    out = []
    for p in REPORTS.glob("curve-c2f-int8-*ms.json"):
        m = re.fullmatch(r"curve-c2f-int8-(\d+)ms", p.stem)
        if m:
            out.append((float(m.group(1)), json.loads(p.read_text())["summary"]))
    return sorted(out, key=lambda x: x[0])


def curve_table() -> str:
    rows = ["| fixed latency ms | routes | DS | SR % | RC % | instructions % | fallback % of ticks |", "|---" * 7 + "|"]
    for ms, summ in curve():
        s = next(iter(summ.values()))
        instr = "-" if s["instruction_success"] is None else f"{s['instruction_success']:.1f}"  # none issued
        rows.append(f"| {ms:g} | {s['routes']} | **{s['driving_score']:.1f}** | {s['success_rate']:.0f} | "
                    f"{s['route_completion']:.1f} | {instr} | {100 * s['fallback_share']:.1f} |")
    return "\n".join(rows)


def extras_table() -> str:
    """Profiles' latencies, plans followed as made, faults: each against the same routes at its own setting."""
    rows = [HEAD]
    for name, label in (("profile-internvl2-1b-2core", "real size, onnxruntime"),
                        ("profile-internvl2-1b-2core-openvino", "real size, vision on OpenVINO"),
                        ("curve-c2f-int8-500ms", "500 ms, plans shifted"),
                        ("curve-c2f-int8-500ms-noshift", "500 ms, plans as made"),
                        ("faults-c2f-int8", "camera out 8-9 s, planner stalled 15-17 s")):
        if (REPORTS / f"{name}.json").is_file():
            r = load(name)
            for planner, s in r["summary"].items():  # the baselines too where they ran at the profile's latency
                if planner in BASELINES and not name.startswith("profile-"):
                    continue
                rows.append(_row(f"{planner}, {label} ({r['settings']['latency']})", s, s["routes"]))
    return "\n".join(rows)


# the same 12 routes at a fixed 100 ms, in process and through linkvla-run --zenoh's service and CAN; then both
# at their measured latency, where the wire's own time counts
SERVICE = (("curve-c2f-int8-100ms", "in process"),
           ("curve-c2f-int8-100ms-cm", "in process, plans rounded to the bus's 0.01 m (`--can-resolution`)"),
           ("service-c2f-int8-100ms", "through the service: zenoh in, CAN out (`--through-service`)"),
           ("faults-can-c2f-int8", "through the service, the CAN bus down 8-9 s (`--fault can:8:1`)"),
           ("service-inprocess-measured", "in process"),
           ("service-c2f-int8-measured", "through the service"))
TIMINGS = ("planner", "seconds", "planner_ms_p50", "latency_ms_p50")  # what a route's result is, less its timings


def _outcome(route: dict) -> dict:
    return {k: v for k, v in route.items() if k not in TIMINGS}


def service_table() -> str:
    """Each run against the same routes through the service at the same latency setting: how many routes came out
    with the very same result, and how far apart their DS were."""
    refs = {"100 ms": "service-c2f-int8-100ms", "measured": "service-c2f-int8-measured"}
    rows = ["| run | latency | routes | DS | SR % | collisions / route | fallback % of ticks | "
            "routes with the same result as through the service | mean \\|ΔDS\\| per route | plan ms p50 |",
            "|---" * 10 + "|"]
    for name, label in SERVICE:
        if not (REPORTS / f"{name}.json").is_file():
            continue
        r = load(name)
        routes = _model(r)[1]
        n = len(routes)
        ref_name = refs[r["settings"]["latency"]]
        same = gap = "-"
        if name != ref_name and r["settings"]["faults"] == []:
            ref = {x["seed"]: x for x in _model(load(ref_name))[1]}
            same = f"{sum(_outcome(x) == _outcome(ref[x['seed']]) for x in routes)} of {n}"
            gap = f"{sum(abs(x['driving_score'] - ref[x['seed']]['driving_score']) for x in routes) / n:.1f}"
        col = sum(x["infractions"]["collision_vehicle"] + x["infractions"]["collision_static"] for x in routes) / n
        rows.append(f"| {label} | {r['settings']['latency']} | {n} | **{sum(x['driving_score'] for x in routes) / n:.1f}** | "
                    f"{100 * sum(x['success'] for x in routes) / n:.0f} | {col:.2f} | "
                    f"{100 * sum(x['fallback_share'] for x in routes) / n:.1f} | {same} | {gap} | "
                    f"{statistics.median([x['planner_ms_p50'] for x in routes]):.1f} |")
    return "\n".join(rows)


# how long a run takes: one process planning on both cores against one route per core (--jobs), each pair the
# same routes and planners
TIMES = ("default-c2f-int8", "default-c2f-int8-jobs2", "service-inprocess-measured", "jobs2-inprocess-measured")


def time_table() -> str:
    rows = ["| report | date | routes | planners | jobs x threads | seconds | model DS | model plan ms p50 |",
            "|---" * 8 + "|"]
    for name in TIMES:
        r = load(name)
        st = r["settings"]
        jobs = st.get("jobs", 1)  # written since --jobs came; the runs before it drove in one process
        label, _ = _model(r)
        s = r["summary"][label]
        rows.append(f"| {name} | {r['date'][:10]} | {st['routes']} | {len(r['summary'])} | "
                    f"{jobs} x {st.get('threads_per_job', st['threads'] // jobs)} | **{r['seconds']:.0f}** | "
                    f"{s['driving_score']:.1f} | {s['planner_ms_p50']:.1f} |")
    return "\n".join(rows)


def noise_table() -> str:
    """The same 12 routes at 100 ms, planned with 2 onnxruntime threads in one process and with 1 in each of two
    jobs: the float sums differ in their last bits, and so do the routes."""
    rows = ["| run | routes | DS | sd of a route's DS | standard error of the mean | routes with the same result | "
            "mean \\|ΔDS\\| per route |", "|---" * 7 + "|"]
    base = _model(load("curve-c2f-int8-100ms"))[1]
    for name, label in (("curve-c2f-int8-100ms", "one process, 2 threads"), ("noise-c2f-int8-100ms-jobs2", "two jobs, 1 thread each")):
        routes = _model(load(name))[1]
        ds = [x["driving_score"] for x in routes]
        n, mean, sd = len(ds), statistics.mean(ds), statistics.stdev(ds)
        same = sum(_outcome(x) == _outcome(y) for x, y in zip(routes, base, strict=True))
        gap = sum(abs(x["driving_score"] - y["driving_score"]) for x, y in zip(routes, base, strict=True)) / n
        rows.append(f"| {label} | {n} | **{mean:.1f}** | {sd:.1f} | {sd / n ** 0.5:.1f} | {same} of {n} | {gap:.1f} |")
    return "\n".join(rows)


# Recipes tried against the default (docs/notebook/2026-12-22-closed-loop-recipes.md): each bundle closed loop on the
# same 50 routes with two jobs, and open loop (linkvla-eval) in one run with the default: (drive report, bundle as
# the eval report names it, recipe)
RECOVERY = (("default-f4a16b26-c2f-int8-jobs2", "default-bundle (int8)", "the default's recipe"),
            ("recovery-c2f-int8", "recovery-3000 (int8)", "+ 3,000 recovery views, 30 % at a crawl"),
            ("recovery-nocrawl-c2f-int8", "recovery-3000-nocrawl (int8)", "+ 3,000 recovery views, none at a crawl"))
FREE_SPEED = (("default-f4a16b26-c2f-int8-jobs2", "default-bundle (int8)", "the default's recipe"),
              ("free-speed-c2f-int8", "free-speed-8 (int8)", "the careful driver back to 8 m/s on a free road, from standstill"),
              ("free-speed-lateral-c2f-int8", "free-speed-8-lateral (int8)", "as above, and lane changes and drives towards "
               "an object too"))
WORLD_VIEWS = (("default-f4a16b26-c2f-int8-jobs2", "default-bundle (int8)", "the default's recipe"),
               ("world-views-c2f-int8", "world-views-4000 (int8)", "+ 4,000 world views, labelled with the expert's "
                "law (282c9e4)"),
               ("world-views-scene-law-c2f-int8", "world-views-4000-scene-law (int8)", "labelled with the scenes' careful "
                "driver's law, none under a speed instruction (e2806a6)"),
               ("world-views-dreamers-c2f-int8", "world-views-4000-dreamers (int8)", "and under a speed instruction, "
                "with the scenes' dreamer's law (4c44804)"))

# After the objects family passes its object and the plans are measured in the lane's own metres: the same recipe,
# each a change on the one before, judged open loop against today's scenes (docs/reports/eval/passing-candidates.json)
PASSING = (("default-f4a16b26-c2f-int8-jobs2", "default-bundle (int8)", "the default's recipe"),
           ("world-views-dreamers-c2f-int8", "world-views-4000-dreamers (int8)", "world views, as above (4c44804)"),
           ("world-views-pass-c2f-int8", "world-views-4000-pass (int8)", "the scenes pass the named object; plans "
            "spaced in lane metres (e609e28)"),
           ("world-views-lane-c2f-int8", "world-views-4000-lane (int8)", "and the label's distances to a car and a "
            "stop line in lane metres too (9a77159)"),
           ("world-views-brake-c2f-int8", "world-views-4000-brake (int8)", "the lateral dreamers brake for a car ahead; "
            "the views' label takes a car at the speed its distance allows (d6b3eeb)"),
           ("world-views-hazards-c2f-int8", "world-views-4000-hazards (int8)", "and 2,000 hazard scenes of each kind, "
            "not 1,000 (3cacb99)"))


def candidates_table(candidates: tuple[tuple[str, str, str], ...], eval_report: str) -> str:
    ev = json.loads((REPORTS.parent / "eval" / eval_report).read_text())["results"]
    rows = ["| bundle | recipe | DS | SR % | RC % | off road % | instructions % | collisions / route | timeouts / route | "
            "efficiency % | open loop: mean % | stop line % | lead car % |", "|---" * 13 + "|"]
    for name, bundle, recipe in candidates:
        s = _model_summary(load(name))
        inf, e = s["infractions_per_route"], ev[bundle]["c2f"]
        rows.append(f"| {bundle.split(' ')[0]} | {recipe} | **{s['driving_score']:.1f}** | {s['success_rate']:.0f} | "
                    f"{s['route_completion']:.1f} | {100 * s['off_road_share']:.1f} | {s['instruction_success']:.1f} | "
                    f"{inf['collision_vehicle'] + inf['collision_static']:.2f} | {inf['timeout']:.2f} | {s['efficiency']:.0f} | "
                    f"**{e['mean_success']:.1f}** | {e['reaction']['stop_line']:.0f} | {e['reaction']['lead_car']:.0f} |")
    return "\n".join(rows)


def recovery_table() -> str:
    return candidates_table(RECOVERY, "recovery-candidates.json")


def free_speed_table() -> str:
    return candidates_table(FREE_SPEED, "free-speed-candidates.json")


def world_views_table() -> str:
    return candidates_table(WORLD_VIEWS, "world-views-candidates.json")


def ends_table(candidates: tuple[tuple[str, str, str], ...] = FREE_SPEED) -> str:
    """How a candidate's routes end against the default's: the efficiency of the routes it finishes, and how many
    of the others it stood on for most of the route."""
    rows = ["| bundle | routes finished | their efficiency % (median) | routes timed out | their route completion % "
            "(median) | of those, under 17 % efficiency |", "|---" * 6 + "|"]
    for name, bundle, _ in candidates:
        _, routes = _model(load(name))
        done = [r for r in routes if r["end"] == "finished"]
        late = [r for r in routes if r["end"] == "timeout"]
        standing = [r for r in late if r["efficiency"] < 17.0]
        def median(xs: list[float]) -> str:
            return f"{statistics.median(xs):.0f}" if xs else "-"

        rows.append(f"| {bundle.split(' ')[0]} | {len(done)} | {median([r['efficiency'] for r in done])} | "
                    f"{len(late)} | {median([r['route_completion'] for r in late])} | {len(standing)} |")
    return "\n".join(rows)


def figure() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = curve()
    fig, ax = plt.subplots(figsize=(8, 4.2))
    xs = [max(ms, 10.0) for ms, _ in pts]
    ax.plot(xs, [next(iter(s.values()))["driving_score"] for _, s in pts], "o-", color="tab:blue",
            label="default C2F int8, this world (fixed latency)")
    for name, color in (("profile-internvl2-1b-2core", "tab:red"), ("profile-internvl2-1b-2core-openvino", "tab:orange")):
        if (REPORTS / f"{name}.json").is_file():
            s = _model_summary(load(name))
            ax.axvline(s["latency_ms_p50"], color=color, ls="--", lw=1)
            ax.plot([s["latency_ms_p50"]], [s["driving_score"]], "s", color=color,
                    label=f"{name.removeprefix('profile-')}: measured p50 {s['latency_ms_p50']:.0f} ms")
    s = _model_summary(load(MAIN[0]))
    ax.plot([max(s["latency_ms_p50"], 10.0)], [s["driving_score"]], "*", ms=12, color="tab:green",
            label=f"default at its measured latency ({s['latency_ms_p50']:.1f} ms)")
    for label, (ms, ds) in PAPER.items():
        ax.plot([ms], [ds], "x", color="grey")
        ax.annotate(f"{label} (paper, Bench2Drive, GPU)", (ms, ds), fontsize=7, color="grey",
                    xytext=(4, 3), textcoords="offset points")
    ax.set_xscale("log")
    ax.set_xlabel("planner latency, ms (0 ms drawn at 10)")
    ax.set_ylabel("driving score")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title("Does it still drive at this latency? (12 routes per point)")
    fig.tight_layout()
    fig.savefig(OUT, dpi=110)


FAMILIES = ("lane_change", "objects", "stop", "resume", "slower", "faster", "target_speed")


def families_table(candidates: tuple[tuple[str, str, str], ...] = FREE_SPEED) -> str:
    """Closed-loop instruction success by family, followed / issued over the 50 routes."""
    rows = ["| bundle | " + " | ".join(f.replace("_", " ") for f in FAMILIES) + " |", "|---" * (len(FAMILIES) + 1) + "|"]
    for name, bundle, _ in candidates:
        _, routes = _model(load(name))
        orders = [o for r in routes for o in r["orders"]]
        cells = []
        for f in FAMILIES:
            got = [o["followed"] for o in orders if o["family"] == f]
            cells.append(f"{sum(got)} / {len(got)}" if got else "-")
        rows.append(f"| {bundle.split(' ')[0]} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def bias_table() -> str:
    """docs/figures/speed_bias.py's report: the plan's target speed against keeping the stated speed."""
    r = json.loads((REPORTS / "speed-bias.json").read_text())
    rows = ["| bundle | views | n | mean % | sd % | below the brake line % |", "|---" * 6 + "|"]
    for bundle, by in r["results"].items():
        for views, v in by.items():
            if "bias_pct" not in v:
                continue
            rows.append(f"| {bundle} | {views} | {v['n']} | {v['bias_pct']:+.1f} | {v['sd_pct']:.1f} | "
                        f"{v['below_brake_line_pct']:.1f} |")
    told0 = ["| bundle | told 0 m/s | n | plans the controller would drive off on % |", "|---" * 4 + "|"]
    for bundle, by in r["results"].items():
        for views in ("scenes, told 0 m/s", "world views, told 0 m/s"):
            told0.append(f"| {bundle} | {views.split(',')[0]} | {by[views]['n']} | {by[views]['drive_off_pct']:.1f} |")
    return ("\n".join(rows) + "\n\n" + "\n".join(told0)
            + f"\n\n{r['cpu']['model']}, {r['date'][:10]}; `{' '.join(r['command'])}`.")


def world_views_ends_table() -> str:
    return ends_table(WORLD_VIEWS)


def world_views_families_table() -> str:
    return families_table(WORLD_VIEWS)


def collisions_table(candidates: tuple[tuple[str, str, str], ...]) -> str:
    """Collisions by what was hit, summed over the routes, and on how many routes."""
    rows = ["| bundle | with a car | on routes | with an object | on routes |", "|---" * 5 + "|"]
    for name, bundle, _ in candidates:
        _, routes = _model(load(name))
        cells = []
        for kind in ("collision_vehicle", "collision_static"):
            cells += [str(sum(r["infractions"][kind] for r in routes)), str(sum(r["infractions"][kind] > 0 for r in routes))]
        rows.append(f"| {bundle.split(' ')[0]} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def passing_collisions_table() -> str:
    return collisions_table(PASSING)


def lead_braking_table() -> str:
    """docs/figures/lead_braking.py's report: how often a plan brakes where the expert brakes for a car ahead."""
    r = json.loads((REPORTS.parent / "eval" / "lead-braking.json").read_text())
    rows = ["| bundle | views | plans that brake % | end speed against the label's, m/s |", "|---" * 4 + "|"]
    for bundle, v in r["results"].items():
        rows.append(f"| {bundle} | {v['views']} | **{v['brakes_pct']:.1f}** | {v['end_speed_error_mps']:+.2f} |")
    return "\n".join(rows) + f"\n\n{r['cpu']['model']}, {r['date'][:10]}, {r['revision']}; `{' '.join(r['command'])}`."


def passing_table() -> str:
    return candidates_table(PASSING, "passing-candidates.json")


def passing_families_table() -> str:
    return families_table(PASSING)


# Speed dreams on the world views, after the hazards candidate (docs/reports/eval/speed-dreams-candidates.json)
SPEED_DREAMS = (PASSING[0], PASSING[-1],
                ("world-views-speed-dreams-c2f-int8", "world-views-4000-speed-dreams (int8)", "and each clear-road view "
                 "again, told faster, slower or a target speed (1fc252b)"),
                ("world-views-slow-dreams-c2f-int8", "world-views-4000-slow-dreams (int8)", "told only to slow, or to slow "
                 "to a named speed, from 4 m/s (79c2ded)"))


def speed_dreams_table() -> str:
    return candidates_table(SPEED_DREAMS, "speed-dreams-candidates.json")


def speed_dreams_collisions_table() -> str:
    return collisions_table(SPEED_DREAMS)


def speed_dreams_families_table() -> str:
    return families_table(SPEED_DREAMS)


def speed_split_table() -> str:
    """docs/figures/speed_split.py's report: the speed families open loop, a named speed above or below the car's."""
    r = json.loads((REPORTS.parent / "eval" / "speed-split.json").read_text())
    groups = list(next(iter(r["results"].values())))
    rows = ["| bundle | " + " | ".join(f"{g} %" for g in groups) + " |", "|---" * (len(groups) + 1) + "|"]
    for bundle, by in r["results"].items():
        rows.append(f"| {bundle} | " + " | ".join(f"{by[g]['success_pct']:.0f} (n {by[g]['n']})" for g in groups) + " |")
    return "\n".join(rows) + f"\n\n{r['cpu']['model']}, {r['date'][:10]}, {r['revision']}; `{' '.join(r['command'])}`."


# Drive-off views against the default they were tried on (the notebook's "Drive-off views"; its reports frozen as
# default-c6f54593-*): closed loop on the same 50 routes with two jobs, and the two faults that left it standing
DRIVE_OFFS = (("default-c6f54593-c2f-int8-jobs2", "default-bundle (int8)", "the default's recipe until then (c6f54593)"),
              ("drive-offs-25-c2f-int8", "drive-offs (int8)", "+ drive-off views, each frame under a lane change or an "
               "objects order with probability 0.25 (7e10aef)"),
              ("drive-offs-05-c2f-int8", "drive-offs-05 (int8)", "the same with probability 0.05"))
DRIVE_OFF_FAULTS = (("default-c6f54593-stall-3s-c2f-int8-100ms", "drive-offs-25-stall-3s-c2f-int8-100ms",
                     "drive-offs-05-stall-3s-c2f-int8-100ms"),
                    ("default-c6f54593-faults-can-c2f-int8", "drive-offs-25-faults-can-c2f-int8", "drive-offs-05-faults-can-c2f-int8"))


def drive_offs_table() -> str:
    return candidates_table(DRIVE_OFFS, "drive-offs-candidates.json")


def drive_offs_collisions_table() -> str:
    return collisions_table(DRIVE_OFFS)


def drive_offs_families_table() -> str:
    return families_table(DRIVE_OFFS)


def drive_offs_faults_table() -> str:
    """Each candidate under the faults that brought the default to a stand: the same routes, the same latency."""
    rows = ["| bundle | fault | latency | routes | DS | SR % | routes timed out | routes with a collision |", "|---" * 8 + "|"]
    for reports in DRIVE_OFF_FAULTS:
        for name in reports:
            if not (REPORTS / f"{name}.json").is_file():
                continue
            r = load(name)
            label, routes = _model(r)
            n = len(routes)
            hit = sum(x["infractions"]["collision_vehicle"] + x["infractions"]["collision_static"] > 0 for x in routes)
            rows.append(f"| {label.split(' ')[0]} | {', '.join(r['settings']['faults'])} | {r['settings']['latency']} | {n} | "
                        f"**{sum(x['driving_score'] for x in routes) / n:.1f}** | {100 * sum(x['success'] for x in routes) / n:.0f} | "
                        f"{sum(x['infractions']['timeout'] > 0 for x in routes)} | {hit} |")
    return "\n".join(rows)


# int8 against float32 on many routes at one fixed latency, the measured p50 of both (so the plans' precision is all
# that differs, and the runs do not depend on the machine's load)
PRECISION = (("precision-int8-200", "int8"), ("precision-float32-200", "float32"))


def precision_table() -> str:
    """Each precision's DS and SR on the same routes, and the paired difference float32 - int8 with its standard error."""
    (_, a), (_, b) = (_model(load(name)) for name, _ in PRECISION)
    by = {r["seed"]: r["driving_score"] for r in a}
    diff = [r["driving_score"] - by[r["seed"]] for r in b]
    n, mean = len(diff), statistics.mean(diff)
    rows = ["| bundle | latency | routes | DS | SR % | routes with a collision |", "|---" * 6 + "|"]
    for name, label in PRECISION:
        r = load(name)
        _, routes = _model(r)
        hit = sum(x["infractions"]["collision_vehicle"] + x["infractions"]["collision_static"] > 0 for x in routes)
        rows.append(f"| {label} | {r['settings']['latency']} | {len(routes)} | **{statistics.mean(x['driving_score'] for x in routes):.1f}** | "
                    f"{100 * statistics.mean(x['success'] for x in routes):.0f} | {hit} |")
    rows.append(f"\nfloat32 − int8, route by route: **{mean:+.1f}** DS, standard error {statistics.stdev(diff) / n ** 0.5:.1f} "
                f"({n} routes; {sum(d != 0 for d in diff)} differ).")
    return "\n".join(rows)


PAGE_TABLES = ("main_table", "same_routes_table", "curve_table", "extras_table", "service_table", "time_table",
               "noise_table", "precision_table")  # docs/drive.md
NOTEBOOK_TABLES = ("recovery_table", "free_speed_table", "ends_table", "families_table", "bias_table",
                   "world_views_table", "world_views_ends_table", "world_views_families_table", "passing_table",
                   "passing_collisions_table", "passing_families_table", "lead_braking_table", "speed_dreams_table",
                   "speed_dreams_collisions_table", "speed_dreams_families_table",
                   "speed_split_table", "drive_offs_table", "drive_offs_collisions_table",
                   "drive_offs_families_table", "drive_offs_faults_table")  # docs/notebook/2026-12-22-closed-loop-recipes.md

if __name__ == "__main__":
    if "--notebook" in sys.argv:
        print(*(globals()[name]() for name in NOTEBOOK_TABLES), sep="\n\n")
        raise SystemExit(0)
    print(*(globals()[name]() for name in PAGE_TABLES), sep="\n\n")
    if "--tables" not in sys.argv:
        figure()
        print(f"wrote {OUT}")
