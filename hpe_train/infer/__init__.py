"""Runtime inference: depth frames in, hands (segmentation, 3D joints) out; no training code."""
