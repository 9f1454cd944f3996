"""linkvla-edge: export, run and bridge the LinkVLA driving model on a vehicle computer.

Subpackages: linkvla.export (torch reference model, checkpoint import, ONNX export),
linkvla.runtime (torch-free onnxruntime engine), linkvla.bridge (zenoh and CAN), linkvla.profiling (the CPU's
roofline and the phases' floors), linkvla.apps (the command-line programs).
"""

__version__ = "0.1.0"
