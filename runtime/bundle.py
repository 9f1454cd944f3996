"""Reading a bundle: bundle.json, the graph table, file hashes. The runtime's only view of the exporter.

A bundle directory (written by `linkvla-export`):
    bundle.json      manifest: model config, codebook, token layout, prompt template, graph table, opset,
                     quantization recipe, source, file sizes and SHA-256 hashes, toolkit version
    vision.onnx  prefill.onnx  refine.onnx  decode.onnx   graphs; their weights live in weights.bin
    weights.bin      every weight tensor once (shared by the graphs that use it), 4 KiB aligned
    tokenizer.json   the `tokenizers` file for prompts
    golden.npz       fixed inputs and the PyTorch outputs for them, for `linkvla-export --check`
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from tokenizers import Tokenizer

from .codebook import ActionCodebook
from .prompt import PromptTemplate, load_tokenizer
from .vocab import TokenLayout

BUNDLE_FORMAT = "linkvla-bundle"
BUNDLE_VERSION = 1  # bump when a bundle written by an older exporter can no longer be read


class BundleError(RuntimeError):
    """A bundle is missing, corrupt, truncated or from an incompatible toolkit; the message says which."""


def sha256(path: Path, chunk: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class Bundle:
    path: Path
    manifest: dict

    @classmethod
    def open(cls, path: str | Path, verify: bool = True) -> "Bundle":
        """Read bundle.json; with verify, also check every listed file's size and SHA-256."""
        path = Path(path)
        if not path.is_dir():
            raise BundleError(f"no bundle directory at {path}; write one with `linkvla-export -o {path}`")
        manifest_file = path / "bundle.json"
        if not manifest_file.is_file():
            raise BundleError(f"{path} has no bundle.json; it is not a LinkVLA bundle (write one with linkvla-export)")
        try:
            manifest = json.loads(manifest_file.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise BundleError(f"{manifest_file} is not valid JSON ({e}); the bundle is corrupt, export it again") from None
        if not isinstance(manifest, dict) or manifest.get("format") != BUNDLE_FORMAT:
            raise BundleError(f"{manifest_file}: format is {manifest.get('format') if isinstance(manifest, dict) else None!r}, "
                              f"expected {BUNDLE_FORMAT!r}")
        version = manifest.get("bundle_version")
        if version != BUNDLE_VERSION:
            raise BundleError(
                f"{path}: bundle version {version} written by linkvla-edge {manifest.get('toolkit_version')}; this "
                f"runtime reads version {BUNDLE_VERSION}. Re-export the model with this toolkit's linkvla-export."
            )
        bundle = cls(path=path, manifest=manifest)
        if verify:
            bundle.verify()
        return bundle

    def verify(self) -> None:
        problems = []
        for name, entry in self.manifest["files"].items():
            f = self.path / name
            if not f.is_file():
                problems.append(f"{name}: missing")
            elif f.stat().st_size != entry["bytes"]:
                problems.append(f"{name}: {f.stat().st_size} bytes, expected {entry['bytes']} (truncated or replaced)")
            elif sha256(f) != entry["sha256"]:
                problems.append(f"{name}: SHA-256 differs from bundle.json (corrupt or modified)")
        if problems:
            raise BundleError(f"bundle {self.path} failed verification:\n  " + "\n  ".join(problems)
                              + "\nRe-export it with linkvla-export.")

    # ---- what the runtime needs ----------------------------------------------------------------------
    def graph_file(self, name: str) -> Path:
        return self.path / self.manifest["graphs"][name]["file"]

    def graph_io(self, name: str) -> dict:
        g = self.manifest["graphs"][name]
        return {"inputs": g["inputs"], "outputs": g["outputs"]}

    @property
    def codebook(self) -> ActionCodebook:
        return ActionCodebook.from_dict(self.manifest["codebook"])

    @property
    def layout(self) -> TokenLayout:
        lay = self.manifest["layout"]
        return TokenLayout(text_vocab=lay["text_vocab"], n_action=lay["n_action"])

    @property
    def template(self) -> PromptTemplate:
        return PromptTemplate.from_dict(self.manifest["prompt"]["template"])

    def tokenizer(self) -> Tokenizer:
        return load_tokenizer(self.path / self.manifest["prompt"]["tokenizer"])

    @property
    def image(self) -> dict:
        return self.manifest["image"]

    @property
    def plan(self) -> dict:
        return self.manifest["plan"]
