"""Command line: write a synthetic TotalCapture capture.

    python -m tcjax.synth --out DIR [--subjects 5] [--frames 300] [--width 480 --height 270]
        [--seed 0] [--sequences rom1,walking2,...] [--workers 2]

writes DIR/calibration.cal, DIR/clean_plates/camK.png, DIR/sN/<seq>/... in TotalCapture's layout
and DIR/contact_sheet.png, and prints what it wrote and how fast.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence

from tcjax.synth.capture import DEFAULT_FRAMES, SynthConfig, write_capture
from tcjax.synth.contact_sheet import write_contact_sheet
from tcjax.synth.motion import SEQUENCES


def _sequences(text: str) -> tuple[str, ...]:
    names = tuple(s.strip().lower() for s in text.split(",") if s.strip())
    unknown = [s for s in names if s not in SEQUENCES]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown sequences {unknown}; choose from {SEQUENCES}")
    return names


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m tcjax.synth", description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, help="capture root to write")
    p.add_argument("--subjects", type=int, default=5, help="number of subjects s1..sN")
    p.add_argument("--frames", type=int, default=DEFAULT_FRAMES, help="frames per take")
    p.add_argument("--width", type=int, default=480)
    p.add_argument("--height", type=int, default=270)
    p.add_argument("--fps", type=float, default=60.0, help="frame rate of every stream")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--sequences",
        type=_sequences,
        default=SEQUENCES,
        help="comma-separated takes (default: all 12, rom1..freestyle3)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="parallel processes, one sequence each",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    config = SynthConfig(
        subjects=args.subjects,
        sequences=args.sequences,
        frames=args.frames,
        width=args.width,
        height=args.height,
        fps=args.fps,
        seed=args.seed,
    )
    start = time.perf_counter()
    reports = write_capture(args.out, config, workers=args.workers, progress=not args.no_progress)
    elapsed = time.perf_counter() - start
    sheet = write_contact_sheet(args.out)
    images = sum(r.frames for r in reports) * config.num_cameras
    size = sum(r.bytes_written for r in reports)
    print(
        f"wrote {len(reports)} sequences, {images} images ({config.width}x{config.height}), "
        f"{size / 2**20:.1f} MiB in {elapsed:.1f} s: {images / elapsed:.0f} images/s "
        f"with {args.workers} workers; contact sheet {sheet}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
