"""Stage 1 of MCPDepth: the stereo network (PSMNet with circular attention), its registry and weights.

    model = create_model("mcp-lite")            # or "mcp-deep360", "mcp-3d60", "...-noattn"
    disparity, confidence = model.eval()(left, right)   # (B, 3, H, W) RGB in [0, 1] -> (B, H, W) each
    save_model(model, "stereo.safetensors")     # + stereo.json (the config)
    model = load_model("stereo.safetensors")
"""

from .config import StereoConfig
from .inference import prepare_for_inference
from .model import MCPStereo
from .registry import create_model, list_models, model_config, native_size
from .weights import load_model, load_reference_checkpoint, save_model

__all__ = ["MCPStereo", "StereoConfig", "create_model", "list_models", "load_model", "load_reference_checkpoint",
           "model_config", "native_size", "prepare_for_inference", "save_model"]
