"""Dataset layouts (Deep360, 3D60, 360SD-Net, the native layout).

:mod:`.frames` holds, in one place, the rigs and pair frames of the datasets the paper uses; loaders look
them up there and never restate a camera position, baseline or pair order.
"""
