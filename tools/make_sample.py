"""Make the bundled sample recording datasets/sample/sample.mov (+ .gt.h5, .intrinsics.json).

Deterministic (fixed scene, seed and frame count) and idempotent: when the three files exist
and their ``generator`` metadata names exactly these parameters and this version, it does
nothing. Run with ``make sample`` or ``.venv/bin/python tools/make_sample.py [--force]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

SAMPLE = REPO / "datasets" / "sample" / "sample.mov"
SCENE, SEED, FRAMES = "easy", 7, 75  # 2.5 s; 90 frames came to 5.6 MB, over the 5 MB to commit


def up_to_date(path: Path, generator: str) -> bool:
    """True if ``path`` and its companions exist and were made with ``generator``."""
    import av
    import h5py

    from glovelabel.synth.recording import sidecar_paths

    paths = sidecar_paths(path)
    if not all(p.is_file() for p in paths.values()):
        return False
    try:
        with av.open(str(path)) as c:
            meta = {k.lower(): v for k, v in c.metadata.items()}
            n = c.streams.video[1].frames if len(c.streams.video) > 1 else 0
        with h5py.File(paths["gt"], "r") as f:
            gt_ok = bool(f.attrs.get("complete", False)) and f.attrs.get("generator") == generator
    except Exception:  # noqa: BLE001 - anything unreadable is simply regenerated
        return False
    return meta.get("generator") == generator and gt_ok and n in (0, FRAMES)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--force", action="store_true", help="regenerate even if up to date")
    args = ap.parse_args(argv)

    from glovelabel.synth.recording import exit_cleanly_on_sigterm, generator_string, sidecar_paths, synthesize

    gen = generator_string(SCENE, SEED, FRAMES)
    if not args.force and up_to_date(SAMPLE, gen):
        print(f"{SAMPLE.relative_to(REPO)} is up to date ({gen})")
        return 0
    exit_cleanly_on_sigterm()
    s = synthesize(SAMPLE, FRAMES, SEED, SCENE, force=True, progress=sys.stderr.isatty())
    sizes = {k: p.stat().st_size for k, p in sidecar_paths(SAMPLE).items()}
    print(f"wrote {SAMPLE.relative_to(REPO)}: {FRAMES} frames in {s['seconds']:.1f} s "
          f"({s['frames_per_s']:.2f} frames/s); sizes " + ", ".join(f"{k} {v / 1e6:.2f} MB" for k, v in sizes.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
