"""The shared loop, driven with a tiny task: a NaN loss on rank 1 of 2 stops both ranks cleanly."""

from __future__ import annotations

from hpe_train.engine import load_checkpoint

TINY = """
    from torch import nn
    from glovelabel.errors import TrainingError
    from hpe_train import engine

    def run(ctx, out):
        torch.manual_seed(0)
        model = engine.wrap_model(nn.Linear(3, 1), ctx)
        state = engine.TrainState(model, torch.optim.SGD(model.parameters(), lr=0.01))
        ds = torch.utils.data.TensorDataset(torch.arange(8.0).reshape(8, 1).repeat(1, 3), torch.ones(8, 1))
        loader = engine.make_loader(ds, 2, shuffle=True, ctx=ctx, workers=0, seed=0)

        def loss(model, batch):
            x, y = batch
            return poison(nn.functional.mse_loss(model(x), y)), len(x)

        engine.fit(engine.Task(loss=loss), state, loader, ctx, epochs=3,
                   checkpointer=engine.Checkpointer(out, {"model": "tiny"}, is_main=ctx.is_main),
                   logger=engine.MetricLogger(out, enabled=ctx.is_main))

    ctx = engine.setup_distributed("cpu")
    code = 0
    try:
        run(ctx, sys.argv[1])
    except TrainingError as e:
        print(f"error: {e}", file=sys.stderr)
        code = 2
    finally:
        engine.cleanup_distributed(ctx)
    sys.exit(code)
"""


def test_nan_on_one_rank_stops_every_rank(two_ranks, tmp_path):
    # 8 samples, 2 ranks, batch 2: 2 steps an epoch; rank 1's 3rd loss is epoch 2's first.
    results = two_ranks.run(TINY, [tmp_path / "run"], nan_at=3)
    two_ranks.assert_nan_stopped(results, "epoch 2 step 1")
    assert load_checkpoint(tmp_path / "run" / "last.pt", restore_rng=False)["epoch"] == 1
