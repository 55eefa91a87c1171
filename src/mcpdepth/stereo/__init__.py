"""Stage 1 of MCPDepth: the stereo networks (PSMNet or IGEV-Stereo with circular attention), registry, weights.

    model = create_model("mcp-lite")            # or "mcp-deep360", "mcp-3d60", "igev-lite", "igev-deep360", "...-noattn"
    disparity, confidence = model.eval()(left, right)   # (B, 3, H, W) RGB in [0, 1] -> (B, H, W) each
    save_model(model, "stereo.safetensors")     # + stereo.json (the config)
    model = load_model("stereo.safetensors")
"""

from .config import StereoConfig
from .igev import IGEVStereo
from .igev_config import IGEVConfig
from .igev_weights import load_official_igev_checkpoint
from .inference import prepare_for_inference
from .model import MCPStereo
from .registry import build_model, create_model, list_models, model_config, native_size
from .weights import load_model, load_reference_checkpoint, save_model

__all__ = ["IGEVConfig", "IGEVStereo", "MCPStereo", "StereoConfig", "build_model", "create_model", "list_models",
           "load_model", "load_official_igev_checkpoint", "load_reference_checkpoint", "model_config", "native_size",
           "prepare_for_inference", "save_model"]
