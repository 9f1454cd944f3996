"""What an installed runtime computes on the shipped default bundle: run by the install tests with a fresh venv's
Python (`python tests/runtime_probe.py [BUNDLE]`, JSON on stdout), and imported by them to compute the same in
the test's own environment. The two differ only in the libraries installed (tokenizers 1.x against 0.x, the
lowest allowed numpy and onnxruntime), so equal outputs say those releases serve the runtime alike.
"""

from __future__ import annotations

import json
import sys

DEMO_MODES = ("lane_change", "stop", "objects")


def probe(bundle: str | None = None) -> dict:
    import tokenizers
    from linkvla.core.prompt import build_prompt
    from linkvla.runtime import Engine
    from linkvla.runtime.bundle_cache import default_bundle
    from linkvla.sim.language import instruction
    from linkvla.sim.render import render
    from linkvla.sim.seeds import demo_scenes

    engine = Engine.load(bundle or default_bundle())
    scenes = []
    for scene in demo_scenes(DEMO_MODES):
        frame, said = render(scene), instruction(scene)
        prompt = build_prompt(engine.tokenizer, engine.layout, engine.codebook, n_image_tokens=engine.n_image_tokens,
                              speed=scene.speed, target=scene.targets, instruction=said, template=engine.template)
        plans = {kind: engine.plan(frame, speed=scene.speed, target=scene.targets, instruction=said, plan=kind)
                 for kind in ("c2f", "ar")}
        caption = engine.explain(frame, speed=scene.speed, target=scene.targets, path=plans["c2f"].path,
                                 speed_waypoints=plans["c2f"].speed)
        scenes.append({"instruction": said, "prompt_ids": prompt.ids.tolist(),
                       **{f"{kind}_path": p.path.tolist() for kind, p in plans.items()},
                       **{f"{kind}_valid": p.valid for kind, p in plans.items()},
                       "caption": caption.text})
    return {"tokenizers": tokenizers.__version__, "bundle": str(engine.bundle.path), "scenes": scenes,
            "torch_imported": "torch" in sys.modules}


if __name__ == "__main__":
    out = probe(sys.argv[1] if len(sys.argv) > 1 else None)
    try:
        import torch  # noqa: F401
        out["torch_installed"] = True
    except ImportError:
        out["torch_installed"] = False
    print(json.dumps(out))
