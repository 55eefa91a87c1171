"""Stage 2: from pair disparities to one omnidirectional range map in the reference view.

:mod:`.splat` aligns each pair with the reference grid (range, 3D points, z-buffered forward splat);
:mod:`.classical` fuses any number of aligned maps without training; :mod:`.network` is the project's learned
fusion network (U-Net, "range" or "select" head), :mod:`.mode` the reference's own (``arch="mode"``, which
loads MCPDepth's released checkpoint) and :mod:`.loss` their training losses.
"""

from .classical import fuse_classical
from .loss import log_l1_loss, silog_loss
from .mode import ModeFusionConfig, ModeFusionNet, mode_fusion_from_state
from .network import FusionConfig, FusionNet, load_fusion_net, save_fusion_net
from .splat import (pair_grid_rotation, pair_points, pair_range, pair_to_grid_transform, panoramas_in_grid,
                    splat_pair, splat_points)

__all__ = ["pair_range", "pair_points", "pair_grid_rotation", "pair_to_grid_transform", "splat_points", "splat_pair",
           "panoramas_in_grid", "fuse_classical", "FusionNet", "FusionConfig", "ModeFusionNet", "ModeFusionConfig",
           "mode_fusion_from_state", "save_fusion_net", "load_fusion_net",
           "silog_loss", "log_l1_loss"]
