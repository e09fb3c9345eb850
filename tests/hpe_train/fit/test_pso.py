"""PSO: recovery of a known pose, parameter limits, determinism, the schedule as data."""

from __future__ import annotations

import numpy as np
import pytest

from glovelabel.synth.hand import forward_kinematics
from hpe_train.fit.cloud import hand_cloud
from hpe_train.fit.model import FitModel
from hpe_train.fit.penalty import Objective
from hpe_train.fit.pso import THESIS_SCHEDULE, PSOParams, Stage, pso_stage, run_schedule, thesis_schedule
from hpe_train.fit.refine import refine


def _objective(clean_frame):
    depth, mask, intr = clean_frame
    return Objective(FitModel(), hand_cloud(depth, mask, intr).points)


def _perturbed(true_theta, seed=4, amp=0.05, pos=0.01):
    rng = np.random.default_rng(seed)
    t = true_theta.copy()
    t[3:] = np.clip(t[3:] + rng.uniform(-amp, amp, 23), 0, 1)
    t[:3] += rng.uniform(-pos, pos, 3)
    return t


def _joint_err_mm(a, b):
    return 1000.0 * np.linalg.norm(forward_kinematics(a) - forward_kinematics(b), axis=1).mean()


def test_thesis_schedule_is_data():
    names = [s.name for s in THESIS_SCHEDULE]
    assert names == ["position", "rotation", "thumb", "index", "middle", "ring", "little", "all"]
    assert THESIS_SCHEDULE[0] == Stage("position", (0, 1, 2), 20, 10)
    assert THESIS_SCHEDULE[2].indices == (22, 23, 24, 25) and THESIS_SCHEDULE[2].particles == 15
    assert len(thesis_schedule(all_iterations=0)) == 7


def test_pso_recovers_known_pose(clean_frame, true_theta):
    obj = _objective(clean_frame)
    start = _perturbed(true_theta)
    # This start (joint error ~43 mm, penalty ~11 mm) is one PSO recovers; others of the same
    # size end in a local minimum (docs/fit.md).
    theta, value = run_schedule(obj, start, THESIS_SCHEDULE, PSOParams(), np.random.default_rng(0))
    assert value < obj(start[None])[0] / 2
    assert _joint_err_mm(theta, true_theta) < 0.5 * _joint_err_mm(start, true_theta)
    theta, value = refine(obj, theta, 8)
    assert value < 1.0                                     # mm, mean |SDF|
    assert _joint_err_mm(theta, true_theta) < 5.0


def test_parameter_limits_hold(clean_frame, true_theta):
    obj = _objective(clean_frame)
    start = true_theta.copy()
    start[3:] = np.where(np.arange(23) % 2, 0.0, 1.0)     # every bounded parameter at a limit
    seen = []

    def spy(thetas):
        seen.append(thetas.copy())
        return obj.stage(start, range(26))(thetas)

    stage = Stage("all", tuple(range(26)), 5, 12)
    out, _ = pso_stage(spy, start, stage, PSOParams(radius=0.8), np.random.default_rng(1))
    allx = np.concatenate(seen)
    assert allx[:, 3:].min() >= 0.0 and allx[:, 3:].max() <= 1.0
    assert 0.0 <= out[3:].min() and out[3:].max() <= 1.0
    theta, _ = refine(obj, out, 3)
    assert 0.0 <= theta[3:].min() and theta[3:].max() <= 1.0


def test_same_seed_same_result(clean_frame, true_theta):
    obj = _objective(clean_frame)
    start = _perturbed(true_theta)
    sched = thesis_schedule(iterations=4, all_iterations=0)
    a = run_schedule(obj, start, sched, PSOParams(), np.random.default_rng(7))
    b = run_schedule(obj, start, sched, PSOParams(), np.random.default_rng(7))
    c = run_schedule(obj, start, sched, PSOParams(), np.random.default_rng(8))
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1] == b[1]
    assert not np.array_equal(a[0], c[0])


@pytest.mark.parametrize("bad", [0, 1])
def test_stage_particle_zero_is_start(clean_frame, true_theta, bad):
    obj = _objective(clean_frame)
    stage = Stage("position", (0, 1, 2), bad, 4)
    out, value = pso_stage(obj.stage(true_theta, (0, 1, 2)), true_theta, stage, PSOParams(), np.random.default_rng(0))
    assert value <= obj(true_theta[None])[0] + 1e-9        # never worse than the start
