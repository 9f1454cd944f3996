"""linkvla-edge: export, run and bridge the LinkVLA driving model on a vehicle computer.

Subpackages: linkvla.export (torch reference model, checkpoint import, ONNX export),
linkvla.runtime (torch-free onnxruntime engine), linkvla.bridge (zenoh and CAN).
"""

__version__ = "0.1.0"
