"""What the dataset's metadata records about how it was built and from what.

``options_metadata`` is written when the splits are planned (the build options and the axis
orders of the example's joints and IMUs); ``build_summary`` after the sequences are built (each
sequence's report from ``sequence.build_sequence`` and the protocol sequences the capture lacked).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from data_pipelines.total_capture.options import BuildOptions
from tcjax.geometry.skeleton import IMU_SITES, TOTALCAPTURE_21


def options_metadata(
    options: BuildOptions, cameras: Sequence[int], capture_cameras: int
) -> dict[str, Any]:
    """The build options, the cameras the examples hold, and the orders of the example's joint
    and IMU axes, for the metadata.

    Args:
      options: the config's build options.
      cameras: the calibration's numbers (1-based) of the examples' C cameras, in their order.
      capture_cameras: how many cameras the capture's calibration has.
    """
    return {
        "build_options": dataclasses.asdict(options),
        "joint_names": list(TOTALCAPTURE_21.names),
        "joint_parents": list(TOTALCAPTURE_21.parents),
        "imu_sites": list(IMU_SITES),
        "num_cameras": len(cameras),
        "cameras": [int(k) for k in cameras],
        "capture_cameras": int(capture_cameras),
    }


def build_summary(
    reports: Mapping[str, Mapping[str, Any]], skipped: Mapping[str, Iterable[str]]
) -> dict[str, Any]:
    """The dataset's metadata about its inputs: per sequence the report of ``build_sequence``
    (stream lengths before alignment, frames dropped, matte source), and per split the protocol
    sequences the capture lacked. Sorted, so that equal builds write equal metadata."""
    return {
        "sequences": {label: dict(reports[label]) for label in sorted(reports)},
        "skipped_sequences": {split: sorted(labels) for split, labels in sorted(skipped.items())},
    }
