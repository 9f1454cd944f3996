"""`linkvla-export --check BUNDLE`: is this bundle whole, consistent with its contract, and faithful?

1. bundle.json readable, every file present with its recorded size and SHA-256 (runtime/bundle.py);
2. onnx.checker on every graph, and each graph's inputs and outputs equal to the contract table, which in
   turn must equal the table this toolkit derives from the bundle's model config;
3. the golden cases through onnxruntime against the PyTorch outputs stored at export time:
   float32 within 1e-4 and identical tokens; quantized within the recipe's waypoint bound;
4. with torch installed and the source model reachable, the stored golden outputs against a fresh run
   of the PyTorch model, so a bundle cannot pass with golden data of another model.
"""

from __future__ import annotations

import contextlib
import json
import tempfile
from pathlib import Path

import numpy as np
import onnx
from linkvla.core.bundle_format import MANIFEST_FILE
from linkvla.core.contract import HEAD_GRAPHS, MLP, graph_table, mlp_graph_table
from linkvla.runtime.bundle import Bundle
from linkvla.runtime.phases import DECODER_MODES, Phases

from .check_mlp import check_mlp_golden, check_mlp_golden_into_manifest, check_mlp_source
from .check_report import FLOAT_TOLERANCE, CheckError, CheckReport, check_fresh_golden, torch_missing
from .config import LinkVLAConfig

# What a quantized bundle must keep of the float32 model on the golden scenes (docs/export.md has the
# measurements). min_logit_r: Pearson correlation of goal and last-position logits with PyTorch's.
# c2f_mean_m: mean C2F waypoint deviation in metres; None where no waypoint bound is enforced.
# Trained action rows (the embedded default, a toolkit checkpoint, a LinkVLA checkpoint in InternVL
# layout) have clear margins between action logits, so the waypoints are bounded. Untrained ones (random
# weights, as the real-size profiling exports have, or rows drawn at import for a base InternVL2
# checkpoint) leave the 5,656 action logits nearly tied: a perturbation of a few percent moves the argmax
# to an unrelated cell, so only their logits are bounded.
QUANT_BOUNDS = {"int8": {"min_logit_r": 0.99, "c2f_mean_m": 0.5}, "int4": {"min_logit_r": 0.93, "c2f_mean_m": 1.0}}
UNTRAINED_ACTION_BOUNDS = {"int8": {"min_logit_r": 0.98, "c2f_mean_m": None},
                           "int4": {"min_logit_r": 0.90, "c2f_mean_m": None}}


def action_rows_untrained(source: dict) -> bool:
    """Whether a bundle's action and goal rows were never trained: random weights, or drawn at import
    (export/checkpoint.py records which in the bundle's `source`)."""
    return source.get("kind") == "random" or str(source.get("action_rows", "")).startswith("drawn")


def quant_bounds(recipe: str, source: dict) -> dict:
    return (UNTRAINED_ACTION_BOUNDS if action_rows_untrained(source) else QUANT_BOUNDS)[recipe]


def bounds_text(source: dict) -> str:
    """Which bounds a bundle is held to, and why, for --check's report."""
    if action_rows_untrained(source):
        why = "random weights" if source.get("kind") == "random" else source["action_rows"]
        return f"bounds for untrained action rows ({why}): logits only, no waypoint bound"
    return "bounds for trained action rows (logits and waypoints)"


_DTYPES = {onnx.TensorProto.FLOAT: "float32", onnx.TensorProto.INT64: "int64"}
# Ops that onnxruntime registers in the default ONNX domain although onnx does not define them; the
# transformer optimizer emits them there and onnxruntime loads them only there. onnx.checker sees them
# as contrib ops (it skips schemas of non-standard domains) so that it can check everything else.
ORT_DEFAULT_DOMAIN_OPS = {"SimplifiedLayerNormalization"}


# onnx 1.24 resolves a model's external data only when it checks a file path, and can check a path without
# opening the data files; before 1.24 it checks a model in memory against the working directory's files.
ONNX_CHECKS_FROM_PATH = tuple(int(v) for v in onnx.__version__.split(".")[:2]) >= (1, 24)


def onnx_check(path: Path) -> None:
    proto = onnx.load(str(path), load_external_data=False)
    for node in proto.graph.node:
        if node.domain == "" and node.op_type in ORT_DEFAULT_DOMAIN_OPS:
            node.domain = "com.microsoft"
    if any(n.domain == "com.microsoft" for n in proto.graph.node) and not any(o.domain == "com.microsoft" for o in proto.opset_import):
        proto.opset_import.append(onnx.helper.make_opsetid("com.microsoft", 1))
    if ONNX_CHECKS_FROM_PATH:
        # The patched structure alone goes to a scratch folder: its tensors keep their references, which the
        # checker validates without opening weights.bin; the bundle's SHA-256 of every file checks the data.
        # Nothing is written into the bundle, which may be read-only (the shipped default's is).
        with tempfile.TemporaryDirectory(prefix="linkvla-check-") as scratch:
            onnx.save(proto, str(Path(scratch) / path.name))
            onnx.checker.check_model(str(Path(scratch) / path.name), check_external_data_files=False)
        return
    # Changing the working directory is process-wide, acceptable for this offline command; the alternatives
    # write into the bundle or copy weights.bin (the checker refuses symbolic links).
    with contextlib.chdir(path.parent):
        onnx.checker.check_model(proto)


def _io_of(proto: onnx.ModelProto) -> dict:
    def entries(values):
        return [{"name": v.name, "dtype": _DTYPES.get(v.type.tensor_type.elem_type, str(v.type.tensor_type.elem_type)),
                 "shape": [d.dim_param if d.dim_param else d.dim_value for d in v.type.tensor_type.shape.dim]}
                for v in values]
    return {"inputs": entries(proto.graph.input), "outputs": entries(proto.graph.output)}


def expected_table(bundle: Bundle) -> dict:
    """The contract table this toolkit derives from the bundle's model config, for the bundle's head."""
    if bundle.head == MLP:
        from .simlingo import SimLingoConfig

        return mlp_graph_table(SimLingoConfig.from_dict(bundle.manifest["model"]).graph_dims())
    return graph_table(LinkVLAConfig.from_dict(bundle.manifest["model"]).graph_dims())


def check_contract(bundle: Bundle, report: CheckReport) -> None:
    expected = expected_table(bundle)
    graphs = list(bundle.manifest["graphs"])
    missing = [g for g in HEAD_GRAPHS[bundle.head] if g not in graphs]
    unknown = [g for g in graphs if g not in expected]
    if missing or unknown:
        raise CheckError(f"bundle.json lists the graphs {graphs}: missing {missing}, not in the contract {unknown}")
    for name in graphs:
        path = bundle.graph_file(name)
        try:
            onnx_check(path)
        except (onnx.checker.ValidationError, onnx.onnx_cpp2py_export.checker.ValidationError) as e:
            raise CheckError(f"{path.name}: onnx.checker failed: {str(e).splitlines()[0]}") from None
        got = _io_of(onnx.load(str(path), load_external_data=False))
        if bundle.graph_io(name) != expected[name]:
            raise CheckError(f"bundle.json's table for {name} differs from the contract of its model config")
        if got != expected[name]:
            diff = [f"{kind} {a['name']}: {a['dtype']} {a['shape']}, contract {b['name']}: {b['dtype']} {b['shape']}"
                    for kind in ("inputs", "outputs") for a, b in zip(got[kind], expected[name][kind], strict=False) if a != b]
            if len(got["inputs"]) != len(expected[name]["inputs"]) or len(got["outputs"]) != len(expected[name]["outputs"]):
                diff.append("different number of inputs or outputs")
            raise CheckError(f"{path.name} does not match the contract: " + "; ".join(diff[:5]))
    report.add(f"contract: {len(graphs)} graphs pass onnx.checker and match the table")


def waypoint_deviation(codebook, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-waypoint distance in metres between two token sequences."""
    return np.linalg.norm(codebook.decode(a) - codebook.decode(b), axis=-1)


def _golden_pass(phases: Phases, cases: list[dict], exact: bool) -> tuple[dict, float, float]:
    """The golden cases through one way of running the graphs -> (waypoint deviations per plan, worst float
    error, min logit correlation); exact (float32 on onnxruntime): PyTorch within FLOAT_TOLERANCE, tokens equal."""
    cb, where = phases.codebook, f"{phases.mode} graphs, vision on {phases.backends['vision']}"
    dev: dict[str, list[np.ndarray]] = {"c2f": [], "ar": []}
    worst, min_r = 0.0, 1.0
    for i, case in enumerate(cases):
        embeds = phases.encode_image(case["pixel_values"])
        goal, last, cache = phases.prefill(case["input_ids"], embeds, case["image_positions"], 0, phases.empty_cache())
        # both plans continue this one prompt, as plan_c2f and plan_ar would after their own encode and prefill
        c2f = phases.c2f_after_goals(goal, cache, len(case["input_ids"]))
        ar = phases.ar_after_goals(goal, cache, len(case["input_ids"]))
        dev["c2f"].append(waypoint_deviation(cb, c2f.tokens, case["c2f_tokens"]))
        dev["ar"].append(waypoint_deviation(cb, ar.tokens, case["ar_tokens"]))
        min_r = min([min_r, np.corrcoef(last, case["last_logits"])[0, 1]]
                    + [np.corrcoef(goal[k], case["goal_logits"][k])[0, 1] for k in range(2)])
        if not exact:
            continue
        for what, got, want in (("image_embeds", embeds, case["image_embeds"]), ("goal_logits", goal, case["goal_logits"]),
                                ("last_logits", last, case["last_logits"])):
            err = float(np.abs(got - want).max())
            worst = max(worst, err)
            if err > FLOAT_TOLERANCE:
                raise CheckError(f"golden case {i} ({where}): {what} differs from PyTorch by {err:.2e} (> {FLOAT_TOLERANCE})")
        for what, got, want in (("C2F", c2f.tokens, case["c2f_tokens"]), ("AR", ar.tokens, case["ar_tokens"])):
            if not np.array_equal(got, want):
                raise CheckError(f"golden case {i} ({where}): {what} tokens differ from PyTorch at "
                                 f"{np.flatnonzero(got != want).tolist()}")
    summary = {plan: {"mean": round(float(np.concatenate(v).mean()), 3), "max": round(float(np.concatenate(v).max()), 3)}
               for plan, v in dev.items()}
    return summary, worst, float(min_r)


def _within_bounds(recipe: str, bounds: dict, deviation: dict, min_r: float, where: str) -> None:
    if min_r < bounds["min_logit_r"]:
        raise CheckError(f"{recipe} logits ({where}) correlate {min_r:.4f} with float32, bound {bounds['min_logit_r']}")
    if bounds["c2f_mean_m"] is not None and deviation["c2f"]["mean"] > bounds["c2f_mean_m"]:
        raise CheckError(f"{recipe} C2F waypoints ({where}) deviate {deviation['c2f']['mean']:.2f} m on average from "
                         f"float32, bound {bounds['c2f_mean_m']} m")


def check_golden(bundle: Bundle, report: CheckReport, threads: int = 2) -> None:
    """The golden cases through the decoder graph (what the runtime runs) and through the split prefill /
    refine / decode graphs; the unified run's numbers go into the report."""
    from .bundle import load_golden

    recipe = bundle.manifest["quantization"]["recipe"]
    cases = load_golden(bundle.path / bundle.manifest["golden"])
    exact = recipe == "float32"
    runs = {mode: _golden_pass(Phases(bundle, threads=threads, decoder=mode), cases, exact) for mode in DECODER_MODES}
    (deviation, worst, min_r), split = runs["unified"], runs["split"]
    report.deviation_m, report.min_logit_r = deviation, min_r
    if exact:
        report.add(f"golden: {len(cases)} cases, max error {max(worst, split[1]):.1e} (<= {FLOAT_TOLERANCE:g}), C2F and AR "
                   "tokens identical, through the decoder graph and through the split prefill/refine/decode graphs")
    else:
        bounds = quant_bounds(recipe, bundle.manifest["source"])
        text = "; ".join(f"{p.upper()} mean {d['mean']:.2f} m, max {d['max']:.2f} m" for p, d in deviation.items())
        report.add(f"golden: {len(cases)} cases, {recipe} against PyTorch float32: logit correlation >= {min_r:.4f}; "
                   f"waypoint deviation {text} (the split graphs: r >= {split[2]:.4f}, C2F mean {split[0]['c2f']['mean']:.2f} m); "
                   f"{bounds_text(bundle.manifest['source'])}: r >= {bounds['min_logit_r']}"
                   + (f", C2F mean <= {bounds['c2f_mean_m']} m" if bounds["c2f_mean_m"] is not None else ""))
        for mode, (dev, _, r) in runs.items():
            _within_bounds(recipe, bounds, dev, r, f"{mode} graphs")
    check_openvino(bundle, cases, report, threads)


def check_openvino(bundle: Bundle, cases: list[dict], report: CheckReport, threads: int = 2) -> None:
    """The golden cases with the vision graph on OpenVINO (bf16 where the CPU has it): held to the int8 bounds
    (int4's for an int4 bundle), the fidelity a fast recipe must keep. Said, not skipped silently, without it."""
    try:
        import openvino  # noqa: F401
    except ImportError:
        report.add("openvino: not installed, its vision backend was not checked (pip install 'linkvla-edge[openvino]')")
        return
    recipe = bundle.manifest["quantization"]["recipe"]
    phases = Phases(bundle, threads=threads, vision="openvino")
    dev, _, r = _golden_pass(phases, cases, exact=False)
    bounds = quant_bounds("int4" if recipe == "int4" else "int8", bundle.manifest["source"])
    _within_bounds(recipe, bounds, dev, r, f"vision on {phases.backends['vision']}")
    report.backend_deviation_m[phases.backends["vision"]] = dev
    waypoints = ("no waypoint bound: untrained action rows" if bounds["c2f_mean_m"] is None
                 else f"C2F mean <= {bounds['c2f_mean_m']} m")
    report.add(f"golden, vision on {phases.backends['vision']}: logit correlation >= {r:.4f}; C2F mean "
               f"{dev['c2f']['mean']:.2f} m, AR mean {dev['ar']['mean']:.2f} m (bounds r >= {bounds['min_logit_r']}, "
               f"{waypoints})")


def check_source(bundle: Bundle, report: CheckReport) -> None:
    if torch_missing(report):
        return
    from .bundle import golden_outputs, load_golden
    from .checkpoint import import_internvl, load_checkpoint
    from .default_model import default_model, default_source

    source = bundle.manifest["source"]
    lora = source.get("lora", {}).get("path")
    if source == default_source():
        model, _ = default_model()
    elif source.get("kind") == "checkpoint" and Path(source["path"]).is_dir():
        model = load_checkpoint(source["path"])
    elif source.get("kind") == "internvl" and Path(source["path"]).is_dir() and (lora is None or Path(lora).is_dir()):
        model = import_internvl(source["path"], lora=lora).model
    else:
        report.add(f"source: {source} not reachable here, PyTorch re-run skipped")
        return
    cases = load_golden(bundle.path / bundle.manifest["golden"])
    check_fresh_golden(cases, golden_outputs(model, cases))
    report.add(f"source: PyTorch re-run of {source.get('kind')} model reproduces the golden outputs")


def check_golden_into_manifest(path: Path, threads: int = 2) -> str:
    """Run the golden cases on a fresh bundle and record the result in its bundle.json (not itself hashed)."""
    bundle = Bundle.open(path, verify=False)
    report = CheckReport()
    if bundle.head == MLP:
        return check_mlp_golden_into_manifest(bundle, threads)
    try:
        check_golden(bundle, report, threads)
    finally:
        if report.deviation_m:
            manifest = dict(bundle.manifest)
            manifest["quantization"] = {**manifest["quantization"], "golden_deviation_m": report.deviation_m,
                                        "golden_min_logit_r": round(report.min_logit_r, 5),
                                        "bounds": None if manifest["quantization"]["recipe"] == "float32"
                                        else quant_bounds(manifest["quantization"]["recipe"], manifest["source"]),
                                        "golden_deviation_m_by_vision_backend": report.backend_deviation_m}
            (Path(path) / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2) + "\n")
    return "\n  ".join(report.lines)


def check_bundle(path: str | Path, threads: int = 2) -> CheckReport:
    report = CheckReport()
    bundle = Bundle.open(path, verify=True)
    report.add(f"files: {len(bundle.manifest['files'])} present, sizes and SHA-256 match bundle.json")
    check_contract(bundle, report)
    if bundle.head == MLP:
        check_mlp_golden(bundle, report, threads)
        check_mlp_source(bundle, report)
        return report
    check_golden(bundle, report, threads)
    check_source(bundle, report)
    return report
