"""Pose training on 2 Gloo processes: a NaN loss on rank 1 stops both ranks (it used to raise on
rank 1 only and leave rank 0 in the gradient all-reduce)."""

from __future__ import annotations

from hpe_train.engine import load_checkpoint

POSE = """
    import importlib.util
    import hpe_train.pose.loss as pl
    from glovelabel.errors import TrainingError
    from hpe_train.pose.train import TrainConfig, train

    spec = importlib.util.spec_from_file_location("pose_conftest", sys.argv[3])
    conf = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(conf)
    real = pl.pose_loss

    def maybe_nan(*a, **k):
        loss, parts = real(*a, **k)
        return poison(loss), parts

    pl.pose_loss = maybe_nan
    cfg = TrainConfig(data=sys.argv[1], out=sys.argv[2], model=conf.register_tiny(), test_subjects=("P2",),
                      epochs=3, batch_size=8, workers=0, device="cpu", threads=1)
    try:
        train(cfg, progress=False)
    except TrainingError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
"""


def test_nan_on_rank_1_stops_both_ranks(two_ranks, tmp_path, pose_data, repo_root):
    conftest = repo_root / "tests" / "hpe_train" / "pose" / "conftest.py"
    # 48 training crops, global batch 8 (4 a rank): 6 steps an epoch; rank 1's 8th loss is epoch 2, step 2.
    results = two_ranks.run(POSE, [pose_data, tmp_path / "run", conftest], nan_at=8)
    two_ranks.assert_nan_stopped(results, "epoch 2 step 2")
    assert load_checkpoint(tmp_path / "run" / "last.pt", restore_rng=False)["epoch"] == 1
