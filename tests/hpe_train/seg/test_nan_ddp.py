"""`hpe-train seg train` on 2 Gloo processes: a NaN loss on rank 1 stops both with one error line."""

from __future__ import annotations

from hpe_train.engine import load_checkpoint

SEG = """
    from torch import nn
    from glovelabel.cliutil import run_app
    from hpe_train.cli import app

    class MaybeNaN(nn.CrossEntropyLoss):
        def forward(self, a, b):
            return poison(super().forward(a, b))

    nn.CrossEntropyLoss = MaybeNaN
    sys.exit(run_app(app, sys.argv[1:]))
"""


def test_nan_on_rank_1_stops_both_ranks(two_ranks, tmp_path, blob_shards):
    args = ["seg", "train", "--data", tmp_path / "shards", "--out", tmp_path / "ddp", "--val-recordings", "rec-c",
            "--epochs", "2", "--size", "64x48", "--batch-size", "4", "--workers", "0", "--device", "cpu", "--quiet"]
    # 16 training frames, 2 ranks of batch 4: 2 steps an epoch; rank 1's 3rd loss is epoch 2's first.
    results = two_ranks.run(SEG, args, nan_at=3)
    two_ranks.assert_nan_stopped(results, "epoch 2 step 1")
    assert load_checkpoint(tmp_path / "ddp" / "last.pt", restore_rng=False)["epoch"] == 1
