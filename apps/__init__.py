"""linkvla.apps: the programs' floor. Every `[project.scripts]` entry point, each a typed main() over library calls.

    run.py       linkvla-run: plan on frames, a recording, or as the zenoh / CAN / ROS 2 service
    demo.py      linkvla-demo: the main job on the embedded default model
    export.py    linkvla-export: a checkpoint into a bundle, and --check (torch)
    eval.py      linkvla-eval: open-loop instruction following on held-out scenes
    drive.py     linkvla-drive: closed-loop routes with the planner's latency in simulated time
    profile.py   linkvla-profile: a deployment profile's latency budgets on this CPU, and --tune
    train.py     linkvla-train: the tiny LinkVLA on the synthetic world (torch)
    bench.py     linkvla-bench: every benchmark, one subcommand each
    can_dump.py  linkvla-can-dump: check and reassemble plans from a CAN bus or log

Only these modules wire packages together for a command; no module imports one of them (tests/test_layering.py).
"""
