"""Model export: ONNX graphs of the stereo network and an onnxruntime inference path."""
