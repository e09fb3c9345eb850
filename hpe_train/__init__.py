"""hpe_train: HandSeg segmentation and CrossInfoNet / CrossInfoMobileNet 3D hand pose."""

from glovelabel import __version__  # one distribution, one version

__all__ = ["__version__"]
