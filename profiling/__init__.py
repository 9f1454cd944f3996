"""linkvla.profiling: how close each phase is to what this CPU allows. Torch-free, beside the runtime it measures.

    profile_spec.py   a deployment profile (profiles/*.toml): what it deploys, its budgets, what it measured
    profile_run.py    plan N frames under a profile and time each phase
    profile_budget.py the budget check
    profiler.py       the bundle a profile runs, this CPU's roofline for it, the chart
    roofline.py       this CPU's GEMM rates and memory bandwidth, measured
    floors.py         each phase's work, and its floor on a roofline
    tune.py           linkvla-profile --tune: the fastest deployment settings here
    report.py         the header every report carries (command, date, revision, CPU, versions), and its tables
    profile_chart.py  the PNG beside a profile report (matplotlib)
"""
