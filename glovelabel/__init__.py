"""glovelabel: turn coloured-glove RGBD recordings into hand-segmentation datasets."""

__version__ = "0.1.0"
