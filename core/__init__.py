"""linkvla.core: the facts every other package shares, torch-free, importing nothing else of linkvla.

    codebook.py      the log-scaled BEV action grid (paper, section 3.1)
    vocab.py         the unified id space of text, action and goal tokens
    prompt.py        the prompt template and build_prompt
    schedule.py      the C2F and AR plan schedule: positions, tokens, attention; waypoint spacing
    contract.py      the ONNX graph table: names, dtypes, dynamic axes
    camera.py        SimLingo's front camera, its projection, the tile normalisation
    bundle_format.py a bundle's format, files and quantization recipes
    can_layout.py    CAN message ids, plan states, the CAN FD packing
    shipped.py       where the files the package ships are: the default model, its bundle, the tiny tokenizer

The floors above it (docs/model.md draws them; tests/test_layering.py enforces them): runtime and sim import
core; export (torch) and profiling import runtime; bridge and train sit above those, bench above them, and the
programs of apps/ on top are the only modules that wire packages together for a command.
"""
