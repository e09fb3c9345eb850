"""The 21-joint hand of MSRA15 (DESIGN §7), shared by the synthetic hand model, the pose
importers and the pose networks.

MSRA order: 0 wrist; index 1-4, middle 5-8, ring 9-12, little 13-16 (mcp, pip, dip, tip
each); thumb 17-20 (mcp, pip, dip, tip). The palm set is the wrist plus the five MCP joints,
which lie roughly on the palm plane; the finger set is the other 15 in ascending order.
"""

from __future__ import annotations

N_JOINTS = 21
JOINT_NAMES: tuple[str, ...] = (
    "wrist",
    "index_mcp", "index_pip", "index_dip", "index_tip",
    "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip",
    "little_mcp", "little_pip", "little_dip", "little_tip",
    "thumb_mcp", "thumb_pip", "thumb_dip", "thumb_tip",
)
PALM_JOINTS: tuple[int, ...] = (0, 1, 5, 9, 13, 17)
FINGER_JOINTS: tuple[int, ...] = tuple(j for j in range(N_JOINTS) if j not in PALM_JOINTS)
