"""Reading a bundle: bundle.json, the graph table, file hashes. The runtime's only view of the exporter.

What a bundle holds: linkvla.core.bundle_format. Every section the runtime plans with is read through
one accessor here, so a field that export writes and nothing reads shows up as dead in this file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from linkvla.core.bundle_format import BUNDLE_FORMAT, BUNDLE_VERSION, MANIFEST_FILE, sha256
from linkvla.core.codebook import ActionCodebook
from linkvla.core.contract import ACTION_TOKENS, HEAD_GRAPHS
from linkvla.core.prompt import SPECIAL_TOKENS, PromptError, PromptTemplate, load_tokenizer
from linkvla.core.schedule import PlanSchedule
from linkvla.core.text_tokenizer import TextTokenizer
from linkvla.core.vocab import TokenLayout


class BundleError(RuntimeError):
    """A bundle is missing, corrupt, truncated or from an incompatible toolkit; the message says which."""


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
        manifest_file = path / MANIFEST_FILE
        if not manifest_file.is_file():
            raise BundleError(f"{path} has no {MANIFEST_FILE}; it is not a LinkVLA bundle (write one with linkvla-export)")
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
                problems.append(f"{name}: SHA-256 differs from {MANIFEST_FILE} (corrupt or modified)")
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
    def head(self) -> str:
        """The action head the graphs end in (linkvla.core.contract.HEAD_GRAPHS). Version-3 bundles written before
        the MLP head existed have no "head" and hold action tokens: that is what their graph table gives."""
        head = self.manifest.get("head", ACTION_TOKENS)
        if head not in HEAD_GRAPHS:
            raise BundleError(f"{self.path}: action head {head!r}; this runtime plans with {sorted(HEAD_GRAPHS)}. "
                              "Update linkvla-edge, or re-export the model with this one")
        return head

    @property
    def codebook(self) -> ActionCodebook:
        return ActionCodebook.from_dict(self.manifest["codebook"])

    @property
    def layout(self) -> TokenLayout:
        return self._section(TokenLayout.from_dict, "layout")

    @property
    def schedule(self) -> PlanSchedule:
        return self._section(PlanSchedule.from_dict, "plan")

    @property
    def template(self) -> PromptTemplate:
        return PromptTemplate.from_dict(self.manifest["prompt"]["template"])

    def tokenizer(self) -> TextTokenizer:
        prompt = self.manifest["prompt"]
        if tuple(prompt["special_tokens"]) != SPECIAL_TOKENS:
            raise BundleError(f"{self.path}: the bundle's chat-template tokens {prompt['special_tokens']} are not this "
                              f"runtime's {list(SPECIAL_TOKENS)}; re-export it with this toolkit")
        try:
            return load_tokenizer(self.path / prompt["tokenizer"])
        except PromptError as e:
            raise BundleError(f"{self.path}: {e}") from None

    @property
    def image(self) -> dict:
        return self.manifest["image"]

    def _section(self, parse, key: str):
        try:
            return parse(self.manifest[key])
        except (KeyError, TypeError, ValueError) as e:
            raise BundleError(f"{self.path}: {MANIFEST_FILE} section {key!r} is not what this runtime reads ({e}); "
                              "re-export the bundle with this toolkit's linkvla-export") from None
