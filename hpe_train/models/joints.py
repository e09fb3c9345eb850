"""Joint sets of the 21-joint MSRA15 hand (DESIGN §7) shared by the pose networks and their loss.

MSRA order: 0 wrist; index 1-4, middle 5-8, ring 9-12, little 13-16 (mcp, pip, dip, tip each);
thumb 17-20 (mcp, pip, dip, tip). The palm set is the wrist plus the five MCP joints, which lie
roughly on the palm plane; the finger set is the other 15 joints in ascending index order.
"""

from __future__ import annotations

from glovelabel.joints import FINGER_JOINTS, PALM_JOINTS
from glovelabel.joints import N_JOINTS as NUM_JOINTS

# Heatmaps of every pose head are predicted at this size (pixels, for a 96x96 input crop).
HEATMAP_SIZE = 24
INPUT_SIZE = 96

__all__ = ["FINGER_JOINTS", "HEATMAP_SIZE", "INPUT_SIZE", "NUM_JOINTS", "PALM_JOINTS"]
