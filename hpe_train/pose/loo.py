"""Leave-one-subject-out (§5.3.4, Table 3): one model per held-out subject, resumable fold by fold.

``RUN/loo.json`` records the plan; fold ``s`` trains in ``RUN/fold-<s>/`` on every other subject.
A fold with ``done.json`` is skipped, a fold with ``last.pt`` resumes from it. Folds run in this
process one after another, or as concurrent child processes, one per entry of ``fold_devices``
(``cuda:0,cuda:1``: two folds at a time, one per GPU); ``only_fold`` runs a single fold so a user
can start one process per GPU (or per machine) by hand. The report is written once every fold
is finished.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

from glovelabel.errors import ConfigError, TrainingError
from hpe_train.pose.train import DONE, TrainConfig, train

PLAN = "loo.json"


def fold_dir(run: Path, subject: str) -> Path:
    """Folder of the fold that holds out ``subject``: ``RUN/fold-<subject>``."""
    return Path(run) / f"fold-{subject}"


def fold_state(run: Path, subject: str) -> str:
    """``done``, ``partial`` (has a checkpoint) or ``new``."""
    d = fold_dir(run, subject)
    if (d / DONE).exists():
        return "done"
    if (d / "last.pt").exists():
        return "partial"
    return "new"


def _plan(base: TrainConfig, subjects: list[str], run: Path) -> dict:
    from glovelabel.atomic import write_json

    plan = {"subjects": subjects, "config": {k: v for k, v in base.to_dict().items()
                                             if k not in ("out", "test_subjects", "train_subjects")}}
    p = run / PLAN
    if p.exists():
        old = json.loads(p.read_text())
        keep = ("workers", "device", "threads", "epochs", "data", "channels_last")
        a = {k: v for k, v in old["config"].items() if k not in keep}
        b = {k: v for k, v in plan["config"].items() if k not in keep}
        if a != b or old["subjects"] != subjects:
            diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
            raise ConfigError(f"{p}: this run was started with different options "
                              f"({', '.join(diff) or 'subjects'}); use the same ones or another --out")
    run.mkdir(parents=True, exist_ok=True)
    write_json(p, plan)
    return plan


def fold_args(base: TrainConfig, subject: str, run: Path, device: str) -> list[str]:
    """CLI arguments of ``hpe-train pose train`` for one fold (used for child processes)."""
    a = ["pose", "train", "--data", base.data, "--model", base.model, "--test-subjects", subject,
         "--out", str(fold_dir(run, subject)), "--epochs", str(base.epochs), "--batch-size", str(base.batch_size),
         "--lr", str(base.lr), "--weight-decay", str(base.weight_decay), "--lr-decay", str(base.lr_decay),
         "--heatmap-weight", str(base.heatmap_weight), "--cube-mm", str(base.cube_mm),
         "--workers", str(base.workers), "--seed", str(base.seed), "--device", device,
         "--threads", str(base.threads), "--max-train-frames", str(base.max_train_frames), "--resume",
         "--no-progress"]
    if not base.augment:
        a.append("--no-augment")
    if not base.channels_last:
        a.append("--no-channels-last")
    return a


def run_loo(base: TrainConfig, run: str | Path, subjects: list[str] | None = None,
            fold_devices: list[str] | None = None, only_fold: str | None = None, progress: bool = True,
            report: bool = True, log=print) -> dict:
    """Train and evaluate every fold; returns {subject: state} after the run.

    ``base``: options shared by the folds (its ``out`` / subject fields are ignored).
    ``subjects``: the folds (default: every subject in the data). ``only_fold``: run just this
    subject's fold (or its index in ``subjects``).
    """
    from hpe_train.pose.shards import open_dataset_dir

    run = Path(run)
    available = list(open_dataset_dir(base.data))
    subjects = list(subjects) if subjects else available
    for s in subjects:
        if s not in available:
            raise ConfigError(f"subject {s} is not in {base.data} (have {', '.join(available)})")
    if len(available) < 2:
        raise ConfigError("leave-one-subject-out needs at least two subjects in the data")
    _plan(base, subjects, run)
    todo = subjects
    if only_fold is not None:
        s = subjects[int(only_fold)] if only_fold.isdigit() else only_fold
        if s not in subjects:
            raise ConfigError(f"--fold {only_fold}: not one of {', '.join(subjects)}")
        todo = [s]
    pending = []
    for s in todo:
        st = fold_state(run, s)
        if st == "done":
            log(f"fold {s}: finished, skipped")
        else:
            log(f"fold {s}: {'resuming' if st == 'partial' else 'starting'}")
            pending.append(s)
    if fold_devices:
        _run_children(base, run, pending, fold_devices, log)
    else:
        for s in pending:
            cfg = replace(base, out=str(fold_dir(run, s)), test_subjects=(s,), train_subjects=())
            train(cfg, resume=True, progress=progress, log=lambda m, s=s: log(f"[{s}] {m}"))
    states = {s: fold_state(run, s) for s in subjects}
    if report and all(v == "done" for v in states.values()):
        from hpe_train.pose.report import write_report

        md = write_report(run, run / "report")
        log(f"report: {md}")
    return states


def _run_children(base: TrainConfig, run: Path, pending: list[str], devices: list[str], log) -> None:
    """Run folds as ``hpe-train pose train`` child processes, at most one per device at a time."""
    queue = list(pending)
    # Keyed by slot, not by device name: "cpu,cpu" means two concurrent folds on the CPU.
    busy: dict[int, tuple[str, subprocess.Popen, object]] = {}
    failed = []
    try:
        while queue or busy:
            for slot, dev in enumerate(devices):
                if slot not in busy and queue:
                    s = queue.pop(0)
                    d = fold_dir(run, s)
                    d.mkdir(parents=True, exist_ok=True)
                    logf = open(d / "train.log", "a")
                    p = subprocess.Popen([sys.executable, "-m", "hpe_train.cli", *fold_args(base, s, run, dev)],
                                         stdout=logf, stderr=subprocess.STDOUT)
                    busy[slot] = (s, p, logf)
                    log(f"fold {s}: started on {dev} (pid {p.pid}, log {d / 'train.log'})")
            for slot, (s, p, logf) in list(busy.items()):
                if p.poll() is not None:
                    logf.close()
                    del busy[slot]
                    if p.returncode == 0:
                        log(f"fold {s}: finished on {devices[slot]}")
                    else:
                        failed.append(s)
                        log(f"fold {s}: FAILED on {devices[slot]} (exit {p.returncode}; see "
                            f"{fold_dir(run, s) / 'train.log'})")
            time.sleep(0.5)
    finally:
        for _s, p, logf in busy.values():  # interrupted: stop our own children, keep their checkpoints
            p.terminate()
            p.wait(timeout=30)
            logf.close()
    if failed:
        raise TrainingError(f"fold(s) {', '.join(failed)} failed; rerun the same command to resume them")
