"""linkvla.core: the facts every other package shares, torch-free, importing nothing else of linkvla.

    codebook.py      the log-scaled BEV action grid (paper, section 3.1)
    vocab.py         the unified id space of text, action and goal tokens
    prompt.py        the prompt template and build_prompt
    schedule.py      the C2F and AR plan schedule: positions, tokens, attention; waypoint spacing
    contract.py      the ONNX graph table: names, dtypes, dynamic axes
    camera.py        SimLingo's front camera, its projection, the tile normalisation
    bundle_format.py a bundle's format, files and quantization recipes
    can_layout.py    CAN message ids, plan states, the CAN FD packing
    embedded.py      the shipped default model and tiny tokenizer (core/assets/)

The layering above it (docs/model.md draws it; tests/test_layering.py enforces it): runtime and sim
import core; bridge imports runtime; export (torch) imports core, runtime and sim; train imports export;
the command-line entry points sit on top and are the only modules that wire packages together.
"""
