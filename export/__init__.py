"""nutsedge export: torch model -> ONNX contract, parity and benchmarks."""
