"""The thesis's published sizes of the pose networks, the reference the tests and
`tools/bench/bench_pose_models.py` compare against (DESIGN §7, Table 3, §6 / §6.3 text)."""

from __future__ import annotations

#: Table 3: (params, mult-adds per 1x96x96 sample).
THESIS_SIZES: dict[str, tuple[int, int]] = {
    "crossinfonet": (23_936_648, 571_304_480),
    "crossinfomobilenet-640": (10_768_376, 240_580_968),
    "crossinfomobilenet-640-d0.4": (10_768_376, 240_580_968),
    "crossinfomobilenet-640-d0.6": (10_768_376, 240_580_968),
    "crossinfomobilenet-1024": (16_765_304, 246_576_360),
    "crossinfomobilenet-512": (8_900_472, 238_713_576),
    "crossinfomobilenet-128": (3_689_976, 233_504_616),
    "crossinfomobilenet-64": (2_878_904, 232_693_800),
}
#: Per-subnetwork (params, mult-adds) from the text, given to 2-4 significant digits.
THESIS_PARTS: dict[str, dict[str, tuple[float, float]]] = {
    "crossinfonet": {"extractor": (1.4e6, 349.007e6), "refiner": (1.36e6, 201.132e6),
                     "regressor": (21.16e6, 21.165e6)},
    "crossinfomobilenet-640": {"extractor": (1.0e6, 74.4e6), "refiner": (1.08e6, 157.4e6),
                               "regressor": (8.68e6, 8.68e6)},
}
#: §6.8: ms/sample at batch 128 on a GTX 1070.
THESIS_MS_PER_SAMPLE: dict[str, float] = {"crossinfonet": 0.94, "crossinfomobilenet-640": 0.60}
