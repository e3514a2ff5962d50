"""human36m dataset: Human3.6M (Ionescu et al., TPAMI 2014), vision only, an example per kept frame.

Build (manual download; see ``MANUAL_DOWNLOAD_INSTRUCTIONS``)::

    python -m data_pipelines.human36m --manual_dir <release root> --data_dir <tfds dir>

Read, without TensorFlow::

    tfds.data_source("human36m/pvh", split="test", data_dir=<tfds dir>)

The example's contract is ``tcjax.data.protocol_h36m`` (docs/human36m.md); the work is done by
``sequence`` beside this file, which reuses the total_capture builder's per-sequence functions.
Every sequence's files are opened (headers) when the splits are planned, so bad input fails
before the first frame is built. Sequences are built in the calling process.
"""

from __future__ import annotations

import dataclasses
import logging
import time

import tensorflow_datasets as tfds

from data_pipelines.human36m import crops, sequence
from data_pipelines.human36m.options import BuildOptions
from tcjax.data.protocol_h36m import CAMERA_IDS, H36M_17, PROTOCOL, example_spec
from tcjax.formats import human36m as h36m
from tcjax.formats import totalcapture as tc

logger = logging.getLogger(__name__)

_HOMEPAGE = "http://vision.imar.ro/human3.6m/"

MANUAL_DOWNLOAD_INSTRUCTIONS = """\
Human3.6M is licensed for research after registration and cannot be downloaded automatically.
Request it at http://vision.imar.ro/human3.6m/, unpack the per-subject archives (S1, S5, S6, S7,
S8, S9, S11: Videos, D3 Positions, Segments/ground_truth_bs) so that `manual_dir` holds:

  <manual_dir>/S9/MyPoseFeatures/D3_Positions/<Action n>.cdf
  <manual_dir>/S9/Videos/<Action n>.<camera>.mp4             camera: 54138969 55011271 ...
  <manual_dir>/S9/MySegmentsMat/ground_truth_bs/<Action n>.<camera>.mat
  <manual_dir>/camera-parameters.json                        the cameras: the community JSON of
                                                             github.com/karfly/human36m-camera-parameters
Absent subjects are skipped; the metadata says what was renamed, trimmed or skipped, and why.
"""


@dataclasses.dataclass(eq=False)
class Human36mConfig(tfds.core.BuilderConfig):
    """A BuilderConfig carrying the ``BuildOptions`` of its examples."""

    options: BuildOptions = dataclasses.field(default_factory=BuildOptions)


def _features(options: BuildOptions) -> tfds.features.FeaturesDict:
    features: dict[str, tfds.features.FeatureConnector] = {
        "sequence": tfds.features.Text(), "action": tfds.features.Text()}
    spec = example_spec(options.output, options.grid_size, options.crop_px)
    for key, (shape, dtype) in spec.items():
        compress = key in ("volume", "crops")
        features[key] = tfds.features.Tensor(
            shape=shape, dtype=dtype,
            encoding=tfds.features.Encoding.ZLIB if compress else tfds.features.Encoding.NONE)
    return tfds.features.FeaturesDict(features)


class Builder(tfds.core.GeneratorBasedBuilder):
    """DatasetBuilder for human36m (see the module docstring)."""

    VERSION = tfds.core.Version("1.0.0")
    RELEASE_NOTES = {"1.0.0": "Configs pvh and crops; splits train (S1, S5-S8), test (S9, S11)."}
    MANUAL_DOWNLOAD_INSTRUCTIONS = MANUAL_DOWNLOAD_INSTRUCTIONS
    BUILDER_CONFIGS = [
        Human36mConfig(
            name="pvh",
            description="Every 5th frame (stride 5: 10 Hz of the 50 Hz poses), a 30³ PVH "
            "(uint8 ×255) on a 2.4 m cube at the performer from the 4 given masks "
            "(ground_truth_bs), and the 17 joints in metres.",
            options=BuildOptions(output="pvh", stride=5)),
        Human36mConfig(
            name="crops",
            description="Every 5th frame (stride 5), per view a 64×64 crop around the "
            "performer's centre found from the masks (2.2 m at its depth), with the 17 joints "
            "projected into the image and the crop.",
            options=BuildOptions(output="crops", stride=5)),
    ]
    DEFAULT_CONFIG_NAME = "pvh"

    @property
    def options(self) -> BuildOptions:
        return self.builder_config.options

    def _info(self) -> tfds.core.DatasetInfo:
        return self.dataset_info_from_configs(
            features=_features(self.options), supervised_keys=None, homepage=_HOMEPAGE,
            metadata=tfds.core.MetadataDict())

    def _split_generators(self, dl_manager: tfds.download.DownloadManager):
        index = h36m.index_release(dl_manager.manual_dir)
        if index.camera_file is None:
            raise tc.FormatError(h36m.camera_file_path(index.root), None, "file not found "
                                 "(the community camera JSON; see MANUAL_DOWNLOAD_INSTRUCTIONS)")
        camera_json = h36m.load_camera_json(index.camera_file)
        self._reports, plans = {}, {}
        for split, subjects in PROTOCOL.items():
            plans[split] = []
            for entry in index.of_subjects(subjects):
                plan, skipped = sequence.plan_sequence(entry, index.camera_file, camera_json)
                self._reports[entry.label] = sequence.sequence_report(plan, entry, skipped,
                                                                      self.options)
                if plan is not None:
                    plans[split].append(plan)
        plans = {split: p for split, p in plans.items() if p}
        if not plans:
            raise ValueError(f"{index.root}: no sequence of S1, S5-S9, S11 found; see "
                             "MANUAL_DOWNLOAD_INSTRUCTIONS for the layout")
        self.info.metadata.update({
            "build_options": dataclasses.asdict(self.options),
            "joint_names": list(H36M_17.names), "joint_parents": list(H36M_17.parents),
            "joint_source_indices": list(H36M_17.source_indices),
            "camera_ids": list(CAMERA_IDS), "world": "metres, +y up (the release's +z up "
            "turned by tcjax.formats.human36m.H36M_TO_WORLD)",
            "unrecognised_files": sorted(index.unrecognised),
            "subaction_counts_not_2": {k: v for k, v in sorted(index.subaction_counts.items())
                                       if v != 2},
            "absent_subjects": [s for subjects in PROTOCOL.values() for s in subjects
                                if s not in index.subjects()],
        })  # fmt: skip
        return {split: self._generate_examples(p) for split, p in plans.items()}

    def _generate_examples(self, plans: list[sequence.SequencePlan]):
        """Yields (key, example) for every kept frame of every sequence of a split."""
        make = sequence.pvh_examples if self.options.output == "pvh" else crops.crop_examples
        for i, plan in enumerate(plans, start=1):
            start, n = time.perf_counter(), 0
            for key, example in make(plan, self.options):
                n += 1
                yield key, example
            logger.info("%s: %d examples (%d/%d sequences, %.1f s)", plan.entry.label, n, i,
                        len(plans), time.perf_counter() - start)
        self.info.metadata.update(
            {"sequences": {k: self._reports[k] for k in sorted(self._reports)}})
