"""3D hand pose: MSRA15 import (``msra``), pose shards (``shards``), §6.4 crops (``preprocess``),
§6.5 augmentation, §6.6 heatmaps and loss, training (``train``), leave-one-subject-out (``loo``),
metrics (``evaluate``), the mean-pose baseline and reports. See docs/pose.md."""
