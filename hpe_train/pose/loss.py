"""Loss of §6.6: 0.01 x (hand 21 + palm 6 + finger 15 heatmap MSE) + (hand + palm + finger joint MSE)."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from hpe_train.pose.msra import FINGER_JOINTS, PALM_JOINTS

HEATMAP_WEIGHT = 0.01


def pose_loss(out: dict, joints: torch.Tensor, heatmaps: torch.Tensor,
              heatmap_weight: float = HEATMAP_WEIGHT) -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss and its six terms (floats, for logging).

    ``out``: the model's dict (``joints`` (B,21,3), ``palm_joints`` (B,6,3), ``finger_joints``
    (B,15,3), ``heatmaps`` (B,21,24,24), ``palm_heatmaps``, ``finger_heatmaps``); ``joints``: target
    (B,21,3) normalised by cube/2; ``heatmaps``: target (B,21,24,24). Every term is a plain
    mean-reduced MSE (mean over all elements of the term), as in the thesis; computed in float32
    so AMP outputs do not lose precision.
    """
    palm, finger = list(PALM_JOINTS), list(FINGER_JOINTS)
    j, h = joints.float(), heatmaps.float()
    terms = {
        "hm_hand": F.mse_loss(out["heatmaps"].float(), h),
        "hm_palm": F.mse_loss(out["palm_heatmaps"].float(), h[:, palm]),
        "hm_finger": F.mse_loss(out["finger_heatmaps"].float(), h[:, finger]),
        "j_hand": F.mse_loss(out["joints"].float(), j),
        "j_palm": F.mse_loss(out["palm_joints"].float(), j[:, palm]),
        "j_finger": F.mse_loss(out["finger_joints"].float(), j[:, finger]),
    }
    total = heatmap_weight * (terms["hm_hand"] + terms["hm_palm"] + terms["hm_finger"]) \
        + terms["j_hand"] + terms["j_palm"] + terms["j_finger"]
    return total, {k: float(v.detach()) for k, v in terms.items()}
