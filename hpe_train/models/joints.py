"""Joint sets of the 21-joint MSRA15 hand (DESIGN §7) shared by the pose networks and their loss.

MSRA order: 0 wrist; index 1-4, middle 5-8, ring 9-12, little 13-16 (mcp, pip, dip, tip each);
thumb 17-20 (mcp, pip, dip, tip). The palm set is the wrist plus the five MCP joints, which lie
roughly on the palm plane; the finger set is the other 15 joints in ascending index order.
"""

from __future__ import annotations

NUM_JOINTS = 21
PALM_JOINTS: tuple[int, ...] = (0, 1, 5, 9, 13, 17)
FINGER_JOINTS: tuple[int, ...] = tuple(j for j in range(NUM_JOINTS) if j not in PALM_JOINTS)

# Heatmaps of every pose head are predicted at this size (pixels, for a 96x96 input crop).
HEATMAP_SIZE = 24
INPUT_SIZE = 96

__all__ = ["FINGER_JOINTS", "HEATMAP_SIZE", "INPUT_SIZE", "NUM_JOINTS", "PALM_JOINTS"]
