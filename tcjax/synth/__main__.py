"""Command line: write a synthetic TotalCapture capture.

    python -m tcjax.synth --out DIR [--subjects 5] [--frames 1200] [--width 480 --height 270]
        [--cameras 8] [--seed 0] [--sequences rom1,walking2,...] [--imu_off magnetic,...]
        [--workers 2] [--no-progress]

writes DIR/calibration.cal, DIR/clean_plates/camK.png, DIR/sN/<seq>/... in TotalCapture's layout
and DIR/contact_sheet.png, and prints what it wrote and how fast. ``--imu_off`` switches off the
named IMU error terms (``tcjax.synth.imu_sim.IMU_TERMS``; docs/synthetic_imu.md).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence

from absl import app, flags
from absl import logging as absl_logging

from tcjax.synth.capture import DEFAULT_FRAMES, SynthConfig, write_capture
from tcjax.synth.contact_sheet import write_contact_sheet
from tcjax.synth.imu_sim import IMU_TERMS, ImuNoise
from tcjax.synth.motion import SEQUENCES

PROGRAM = "python -m tcjax.synth"


class _SequencesParser(flags.ArgumentParser):
    """Comma-separated take names, letter case ignored → a tuple of known lower-case names."""

    syntactic_help = "a comma-separated list of takes"

    def parse(self, argument: str | Sequence[str]) -> tuple[str, ...]:
        text = argument if isinstance(argument, str) else ",".join(argument)
        names = tuple(s.strip().lower() for s in text.split(",") if s.strip())
        unknown = [s for s in names if s not in SEQUENCES]
        if unknown or not names:
            raise ValueError(f"unknown sequences {unknown}; choose from {SEQUENCES}")
        return names

    def flag_type(self) -> str:
        return "list of takes"


def define_flags(flag_values: flags.FlagValues = flags.FLAGS) -> None:
    """Defines the command's flags (module docstring) on ``flag_values``."""
    fv = dict(flag_values=flag_values)
    flags.DEFINE_string("out", None, "capture root to write", required=True, **fv)
    flags.DEFINE_integer("subjects", 5, "number of subjects s1..sN", **fv)
    flags.DEFINE_integer("frames", DEFAULT_FRAMES, "frames per take", **fv)
    flags.DEFINE_integer("width", 480, "image width, pixels", **fv)
    flags.DEFINE_integer("height", 270, "image height, pixels", **fv)
    flags.DEFINE_integer("cameras", 8, "cameras on the ring (TotalCapture's rig has 8)",
                         lower_bound=1, **fv)
    flags.DEFINE_float("fps", 60.0, "frame rate of every stream", **fv)
    flags.DEFINE_integer("seed", 0, "seed of every random choice", **fv)
    flags.DEFINE(_SequencesParser(), "sequences", SEQUENCES,
                 "comma-separated takes (default: all 12, rom1..freestyle3)",
                 serializer=flags.CsvListSerializer(","), **fv)
    flags.DEFINE_list("imu_off", [], f"IMU error terms to switch off, from {list(IMU_TERMS)}",
                      **fv)
    flags.register_validator("imu_off", lambda terms: set(terms) <= set(IMU_TERMS),
                             f"expected names from {list(IMU_TERMS)}", **fv)
    flags.DEFINE_integer("workers", min(2, os.cpu_count() or 1),
                         "parallel processes, one sequence each", **fv)
    flags.DEFINE_bool("no-progress", False, "no progress bar", **fv)


def _write(flag_values: flags.FlagValues) -> int:
    """Writes the capture the parsed ``flag_values`` ask for and its contact sheet; prints a
    summary; returns the exit code."""
    out, workers = flag_values["out"].value, flag_values["workers"].value
    config = SynthConfig(
        subjects=flag_values["subjects"].value,
        sequences=flag_values["sequences"].value,
        frames=flag_values["frames"].value,
        width=flag_values["width"].value,
        height=flag_values["height"].value,
        num_cameras=flag_values["cameras"].value,
        fps=flag_values["fps"].value,
        seed=flag_values["seed"].value,
        noise=ImuNoise().without(*flag_values["imu_off"].value),
    )
    start = time.perf_counter()
    reports = write_capture(out, config, workers=workers,
                            progress=not flag_values["no-progress"].value)
    elapsed = time.perf_counter() - start
    sheet = write_contact_sheet(out)
    images = sum(r.frames for r in reports) * config.num_cameras
    size = sum(r.bytes_written for r in reports)
    print(
        f"wrote {len(reports)} sequences to {out}, {images} images "
        f"({config.width}x{config.height}), "
        f"{size / 2**20:.1f} MiB in {elapsed:.1f} s: {images / elapsed:.0f} images/s "
        f"with {workers} workers; contact sheet {sheet}"
    )
    return 0


def main(argv: Sequence[str]) -> int:
    """absl.app's main: writes the capture as ``flags.FLAGS`` say; returns the exit code."""
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {list(argv[1:])}")
    # absl.app would show every library's INFO lines; the command prints its own summary.
    absl_logging.set_verbosity(absl_logging.WARNING)
    return _write(flags.FLAGS)


def parse_flags(argv: Sequence[str]) -> flags.FlagValues:
    """``argv`` (program name first, as ``sys.argv``) parsed into flags of its own, so that it can
    run beside other commands' flags in one process (tests). Raises ``flags.Error`` naming a bad
    flag, ``app.UsageError`` for arguments that are not flags."""
    flag_values = flags.FlagValues()
    define_flags(flag_values)
    rest = flag_values(list(argv))
    if len(rest) > 1:
        raise app.UsageError(f"unexpected arguments: {rest[1:]}")
    return flag_values


def run(argv: Sequence[str]) -> int:
    """The command line as a call (see ``parse_flags``): a bad flag is one line naming it (code
    2); then as ``main``."""
    try:
        flag_values = parse_flags(argv)
    except (flags.Error, app.UsageError) as e:
        print(f"{PROGRAM}: error: {e}", file=sys.stderr)
        return 2
    return _write(flag_values)


if __name__ == "__main__":
    define_flags()
    app.run(main)
