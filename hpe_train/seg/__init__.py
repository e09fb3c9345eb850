"""HandSeg segmentation: shard datasets, paired augmentation, training, metrics, reports, export.

See docs/segmentation.md for the commands and docs/adr/0004-handseg-training.md for the choices.
"""
