"""linkvla-export: write a deployable bundle, or check one.

    linkvla-export -o bundle                       # the embedded default model, float32
    linkvla-export --quantize -o bundle            # int8 (bare --quantize, as the user's card writes it)
    linkvla-export CKPT --quantize int4 -o bundle  # a toolkit checkpoint or an InternVL2 directory
    linkvla-export BASE --lora ADAPTER --quantize -o bundle   # a PEFT LoRA adapter merged into BASE first
    linkvla-export CKPT --quantize --calibration FRAMES_DIR -o bundle   # calibrate on your camera's frames
    linkvla-export SIMLINGO_DIR --base INTERNVL2_DIR --quantize -o bundle   # SimLingo's published checkpoint
    linkvla-export --check bundle
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

from linkvla.export.quantize import RECIPES
from linkvla.runtime.bundle import BundleError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="linkvla-export", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n", 2)[2])
    p.add_argument("checkpoint", nargs="?", type=Path,
                   help="toolkit checkpoint (linkvla.json) or InternVL2 directory (config.json + safetensors); "
                        "default: the embedded default model")
    p.add_argument("-o", "--output", type=Path, help="bundle directory to write")
    p.add_argument("--base", type=Path, metavar="INTERNVL2_DIR",
                   help="with SimLingo's checkpoint directory (.hydra/config.yaml + checkpoints/*/pytorch_model.pt): "
                        "the InternVL2-1B directory it was trained from, for its config.json and tokenizer")
    p.add_argument("--lora", type=Path, metavar="ADAPTER_DIR",
                   help="a PEFT LoRA adapter directory (adapter_config.json + adapter_model.safetensors) to merge "
                        "into the InternVL2 checkpoint first, scaled by its lora_alpha / r")
    p.add_argument("--quantize", nargs="?", const="int8", default="float32", choices=RECIPES,
                   help="weights: float32 (default), int8 (bare --quantize) or int4")
    p.add_argument("--opset", type=int, default=18, help="ONNX opset (default 18)")
    p.add_argument("--calibration", type=Path, metavar="DIR",
                   help="camera frames (*.png, *.jpg) that calibrate a quantized vision graph's activation ranges "
                        "(default: 7 scenes of the synthetic world, one per instruction family); a few dozen like the "
                        "ones the model will see")
    p.add_argument("--tiles", type=int, help="image tiles per frame (default: the model's, 2 for SimLingo's camera)")
    p.add_argument("--threads", type=int, default=2, help="CPU threads for export and for the parity run (default 2)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing bundle directory")
    p.add_argument("--graph-cache", type=Path, metavar="DIR",
                   help="keep the float32 graphs torch.onnx writes in DIR and reuse them when the same weights are "
                        "exported again, in any recipe (docs/export.md, \"Graph cache\")")
    p.add_argument("--check", type=Path, metavar="BUNDLE", help="validate a bundle instead of writing one")
    return p


def _load(checkpoint: Path | None, lora: Path | None, workdir: Path):
    """(model, tokenizer file, source record); a tokenizer built from slow-tokenizer files is saved in workdir."""
    from linkvla.export.bundle import ExportError
    from linkvla.export.checkpoint import import_internvl, inspect_checkpoint, load_checkpoint
    from linkvla.export.default_model import default_model, default_source

    if checkpoint is None:
        if lora is not None:
            raise ExportError("--lora merges an adapter into an InternVL2 checkpoint directory: give that directory")
        model, tokenizer = default_model()
        return model, tokenizer, default_source()
    ckpt = inspect_checkpoint(checkpoint)
    if ckpt.kind == "checkpoint":
        if lora is not None:
            raise ExportError(f"--lora applies to an InternVL2 checkpoint directory; {checkpoint} is a toolkit "
                              "checkpoint, whose LoRA is merged already")
        return load_checkpoint(checkpoint), checkpoint / "tokenizer.json", {"kind": "checkpoint", "path": str(checkpoint.resolve())}
    imported = import_internvl(checkpoint, lora=lora)
    tokenizer = checkpoint / "tokenizer.json"
    if ckpt.tokenizer != "tokenizer.json":
        tokenizer = workdir / "tokenizer.json"
        imported.tokenizer.save(str(tokenizer))
    return imported.model, tokenizer, imported.source


CALIBRATION_SUFFIXES = (".png", ".jpg", ".jpeg")


def _calibration_frames(folder: Path | None) -> list | None:
    """The frames in `folder`, sorted by name, decoded as the runtime decodes an image file."""
    from linkvla.export.bundle import ExportError
    from linkvla.runtime.preprocess import InputError, load_image

    if folder is None:
        return None
    if not folder.is_dir():
        raise ExportError(f"--calibration {folder}: not a directory; give a folder of camera frames (*.png, *.jpg)")
    files = sorted(f for f in folder.iterdir() if f.suffix.lower() in CALIBRATION_SUFFIXES)
    if not files:
        raise ExportError(f"--calibration {folder}: no {', '.join(CALIBRATION_SUFFIXES)} files in it")
    try:
        return [load_image(f) for f in files]
    except InputError as e:
        raise ExportError(f"--calibration: {e}") from None


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.check:
        from linkvla.export.check import check_bundle

        try:
            report = check_bundle(args.check, threads=args.threads)
        except BundleError as e:
            print(f"linkvla-export --check: FAILED: {e}", file=sys.stderr)
            return 1
        print("\n".join(report.lines))
        print(f"{args.check}: OK")
        return 0
    if args.output is None:
        print("linkvla-export: give -o BUNDLE_DIR (or --check BUNDLE)", file=sys.stderr)
        return 2
    import torch
    from linkvla.export.bundle import ExportError, write_bundle
    from linkvla.export.checkpoint import CheckpointError
    from linkvla.export.simlingo_checkpoint import SimLingoError, is_simlingo_dir

    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    simlingo = args.checkpoint is not None and is_simlingo_dir(args.checkpoint)
    if args.base is not None and not simlingo:
        print(f"linkvla-export: --base goes with SimLingo's checkpoint directory (.hydra/config.yaml and "
              f"checkpoints/*/pytorch_model.pt); {args.checkpoint} is not one", file=sys.stderr)
        return 2
    if simlingo:
        try:
            _export_simlingo(args)
        except SimLingoError as e:
            print(f"linkvla-export: {e}", file=sys.stderr)
            return 2
        except (ExportError, ValueError) as e:
            print(f"linkvla-export: {e}", file=sys.stderr)
            return 1
        return _golden_into_manifest(args, t0)
    try:
        calibration = _calibration_frames(args.calibration)
        with tempfile.TemporaryDirectory(prefix="linkvla-export-") as workdir:
            model, tokenizer, source = _load(args.checkpoint, args.lora, Path(workdir))
            if args.tiles:
                model.cfg = dataclasses.replace(model.cfg, tiles_per_frame=args.tiles)
            write_bundle(model, tokenizer, args.output, recipe=args.quantize, opset=args.opset, source=source,
                         overwrite=args.overwrite, calibration_images=calibration, graph_cache=args.graph_cache,
                         progress=lambda s: print(f"  {s}", flush=True))
    except (ExportError, CheckpointError, ValueError) as e:
        print(f"linkvla-export: {e}", file=sys.stderr)
        return 1
    return _golden_into_manifest(args, t0)


def _export_simlingo(args: argparse.Namespace) -> None:
    """SimLingo's checkpoint (with its --base) -> an MLP-head bundle; SimLingoError names what does not fit."""
    from linkvla.export.simlingo_bundle import write_simlingo_bundle
    from linkvla.export.simlingo_checkpoint import SimLingoError, import_simlingo

    if args.lora is not None or args.graph_cache is not None:
        raise SimLingoError("--lora and --graph-cache are for InternVL2 and toolkit checkpoints; SimLingo's checkpoint "
                            "carries its LoRA, merged at export")
    calibration = _calibration_frames(args.calibration)
    imported = import_simlingo(args.checkpoint, args.base)
    model = imported.model
    if args.tiles:
        model.cfg = dataclasses.replace(model.cfg, tiles_per_frame=args.tiles)
    with tempfile.TemporaryDirectory(prefix="linkvla-export-") as workdir:
        tokenizer = Path(workdir) / "tokenizer.json"
        imported.tokenizer.save(str(tokenizer))
        write_simlingo_bundle(model, tokenizer, args.output, recipe=args.quantize, opset=args.opset,
                              source=imported.source, overwrite=args.overwrite, calibration_images=calibration,
                              progress=lambda s: print(f"  {s}", flush=True))


def _golden_into_manifest(args: argparse.Namespace, t0: float) -> int:
    size = sum(f.stat().st_size for f in args.output.iterdir())
    print(f"wrote {args.output} ({args.quantize}, {size / 1e6:.1f} MB) in {time.perf_counter() - t0:.1f} s")
    from linkvla.export.check import check_golden_into_manifest

    try:
        print("  " + check_golden_into_manifest(args.output, threads=args.threads))
    except BundleError as e:
        print(f"linkvla-export: the bundle was written but fails its golden check: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
