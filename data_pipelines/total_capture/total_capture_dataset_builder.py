"""total_capture dataset: TotalCapture (Trumble et al., BMVC 2017), one example per frame set.

Build (manual download; see ``MANUAL_DOWNLOAD_INSTRUCTIONS``)::

    python -m data_pipelines.total_capture --manual_dir <TotalCapture root> --data_dir <tfds dir>

Read, without TensorFlow::

    tfds.data_source("total_capture/pvh", split="train", data_dir=<tfds dir>)

The description (README.md), citation (CITATIONS.bib) and tags (TAGS.txt) are read by tfds from
beside this file. The work is done by the modules beside it (``options``, ``skeletons``,
``sequence``, ``pool``, ``metadata``) and the dataset's contract by ``tcjax.data.protocol``; this
module only maps them onto tfds. (The tfds test harness forbids ``os`` and ``open`` here, so files
are touched through those modules only.) Code outside the builder reaches it through this module:
``SequenceBuilder`` builds one sequence as a build does, for benchmarks that time or inspect it.

Two things differ from a plain tfds builder. Every file the build will read is checked before the
first frame set is processed (``validate``), so bad input fails in seconds naming the file. And a
rebuild of a finished version (``GenerateMode.REUSE_CACHE_IF_EXISTS``, ``--overwrite``) is built
beside it and swapped in only once finished (``publish``): a rebuild that fails or is killed
leaves the finished dataset as it was, and the next build removes what it left.

The sequences are built by the process pool (``pool``), or by Apache Beam when the build is given
a Beam runner or pipeline options (``DownloadConfig.beam_runner`` / ``beam_options``; ``tfds
build --beam_pipeline_options=...``): then ``_generate_examples`` returns a ``beam.PTransform``
(``beam_build``) and tfds runs the pipeline. Both paths build each sequence with the same
function, so they give the same examples and the same metadata.
"""

from __future__ import annotations

import collections
import copy
import dataclasses
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import tensorflow_datasets as tfds
from etils import epath

from data_pipelines.total_capture import metadata, pool, publish, sequence, skeletons, validate
from data_pipelines.total_capture.options import BuildOptions
from tcjax.data import protocol
from tcjax.formats import totalcapture as tc

_HOMEPAGE = "https://cvssp.org/data/totalcapture/"

MANUAL_DOWNLOAD_INSTRUCTIONS = """\
TotalCapture is licensed for research and cannot be downloaded automatically. Request it at
https://cvssp.org/data/totalcapture/ and unpack it so that `manual_dir` is the capture root:

  <manual_dir>/calibration.cal                               the cameras (TotalCapture: 8)
  <manual_dir>/s1/walking2/TC_S1_walking2_cam1.mp4 ... _cam8.mp4   videos (one per camera)
  <manual_dir>/s1/walking2/gt_skel_gbl_pos.txt               Vicon joint positions (inches)
  <manual_dir>/s1/walking2/gt_skel_gbl_ori.txt               Vicon joint orientations (xyzw)
  <manual_dir>/s1/walking2/s1_walking2_Xsens.sensors         the 13 IMUs
  <manual_dir>/s1/walking2/s1_walking2_calib_imu_bone.txt    IMU → bone calibration
  <manual_dir>/s1/walking2/s1_walking2_calib_imu_ref.txt     IMU reference → world calibration
  ... the same for every subject s1..s5 and sequence rom1-3, walking1-3, acting1-3, freestyle1-3
  (letter case of directory and file names does not matter; absent sequences are skipped).

Mattes, one of:
  <manual_dir>/sN/<seq>/mattes/TC_SN_<seq>_camK_matte.mp4    the sequence's own mattes: a grey
  <manual_dir>/sN/<seq>/mattes/camK/000000.png ...           video, PNG frames, or an .npz of
  <manual_dir>/sN/<seq>/mattes/camK.npz                      (frames, H, W) uint8 or bool
  <manual_dir>/sN/<seq>/clean_plates/camK.png                a clean plate per camera for the
  <manual_dir>/clean_plates/camK.png                         sequence, else for the whole capture
Given mattes are used where a sequence has them for every camera built (matte_source 'auto');
else background subtraction against the clean plates, the sequence's own winning over the
capture's. The metadata records per sequence which (builder.info.metadata["sequences"]).
The IMU AuxFields files (<Seq>_Xsens_AuxFields.sensors) may be present and are not used.
"""


@dataclasses.dataclass(eq=False)
class TotalCaptureConfig(tfds.core.BuilderConfig):
    """A BuilderConfig carrying the ``BuildOptions`` of its examples."""

    options: BuildOptions = dataclasses.field(default_factory=BuildOptions)


def _features(options: BuildOptions) -> tfds.features.FeaturesDict:
    """Every array as a ``Tensor`` feature (Image/Video would need TensorFlow to decode); the
    volume and mattes are mostly zeros, so zlib shrinks them several times over."""
    features: dict[str, tfds.features.FeatureConnector] = {"sequence": tfds.features.Text()}
    num_cameras = None if options.cameras is None else len(options.cameras)
    spec = protocol.example_spec(options.output, options.grid_size, num_cameras,
                                 options.crop_px)
    for key, (shape, dtype) in spec.items():
        compress = key in ("volume", "mattes", "crops")
        features[key] = tfds.features.Tensor(
            shape=shape,
            dtype=dtype,
            encoding=tfds.features.Encoding.ZLIB if compress else tfds.features.Encoding.NONE,
        )
    return tfds.features.FeaturesDict(features)


class Builder(tfds.core.GeneratorBasedBuilder):
    """DatasetBuilder for total_capture (see the module docstring).

    Args:
      num_workers: processes building sequences in parallel (default: ``TCJAX_DATASET_WORKERS``
        from the environment, else one per CPU core); 1 builds in the calling process.
      shared_centres_dir: a directory where the builds of several configs of one capture share
        the performer centres they find (``sequence.SharedCentres``): the second config of
        ``--config pvh,crops`` finds none itself, and ``crops`` then reads no mattes. None (the
        default): this build finds its own. The pool path only (not Beam's workers).
      **kwargs: as ``tfds.core.GeneratorBasedBuilder`` (data_dir, config, ...).
    """

    VERSION = tfds.core.Version("1.3.0")
    RELEASE_NOTES = {
        "1.0.0": "Initial release: configs pvh and mattes, the paper's splits.",
        "1.1.0": "Any number of cameras (the calibration's); camera subsets as configs "
        "(pvh_cams1357, pvh_cams2468); the paper's sampling (pvh_paper); given mattes as PNG "
        "frames or .npz; the example's camera_numbers.",
        "1.2.0": "The volume centre's height is fixed above the floor (BuildOptions."
        "centre_height_m, 1.1 m), where it was the mattes' centroid's, which depends on the "
        "body and its mattes; crops are 2.4 m, the cube's face.",
        "1.3.0": "Clean-plate mattes drop specks by their size (tcjax.streams.matting's "
        "min_blob_fraction) where an opening of 1 pixel dropped them by their shape, and with "
        "them limbs a pixel or two wide: legs inside the mattes 0.92-1.0 per subject, where "
        "0.65-0.98.",
    }
    MANUAL_DOWNLOAD_INSTRUCTIONS = MANUAL_DOWNLOAD_INSTRUCTIONS
    BUILDER_CONFIGS = [
        TotalCaptureConfig(
            name="pvh",
            description="Per frame a 30³ PVH volume (uint8 ×255) on a 2.4 m cube at the "
            "performer, from all the capture's cameras.",
            options=BuildOptions(output="pvh"),
        ),
        TotalCaptureConfig(
            name="pvh_cams1357",
            description="As pvh, from cameras 1, 3, 5, 7 only: the training and seen-camera "
            "views of Remelli et al. (CVPR 2020).",
            options=BuildOptions(output="pvh", cameras=(1, 3, 5, 7)),
        ),
        TotalCaptureConfig(
            name="pvh_cams2468",
            description="As pvh, from cameras 2, 4, 6, 8 only: the unseen-camera views of "
            "Remelli et al. (CVPR 2020).",
            options=BuildOptions(output="pvh", cameras=(2, 4, 6, 8)),
        ),
        TotalCaptureConfig(
            name="pvh_paper",
            description="As pvh, sampled as the paper's §3.1: 1 cm voxels from full-resolution "
            "mattes (pvh: 2 cm voxels from mattes at most 240 pixels wide).",
            options=BuildOptions(output="pvh", pvh_voxel_m=0.01, matte_width=None),
        ),
        TotalCaptureConfig(
            name="crops",
            description="Per frame and camera a square crop (64 px, BGR) of 2.4 m at the "
            "performer centre's depth (the centre found from the mattes, no ground truth), with "
            "the ground truth's 2-D joints in full-image and crop pixels and their visibility: "
            "the CPM's input (Tri-CPM).",
            options=BuildOptions(output="crops"),
        ),
        TotalCaptureConfig(
            name="crops_paper",
            description="As crops, at Wei et al.'s CPM input size: 368 px.",
            options=BuildOptions(output="crops", crop_px=368),
        ),
        TotalCaptureConfig(
            name="mattes",
            description="Per frame the soft mattes of all the capture's cameras (uint8 ×255), "
            "240 pixels wide at most.",
            options=BuildOptions(output="mattes"),
        ),
    ]
    DEFAULT_CONFIG_NAME = "pvh"

    def __init__(self, *, num_workers: int | None = None,
                 shared_centres_dir: str | os.PathLike | None = None, **kwargs):
        self._num_workers = pool.default_num_workers() if num_workers is None else num_workers
        self._shared_centres_dir = shared_centres_dir
        self._store: pool.SequenceStore | None = None
        self._use_beam = False  # set per build by _download_and_prepare
        self._beam_build: Any = None  # beam_build.SequenceBuild, on the Beam path
        super().__init__(**kwargs)

    @property
    def options(self) -> BuildOptions:
        return self.builder_config.options

    def _info(self) -> tfds.core.DatasetInfo:
        return self.dataset_info_from_configs(
            features=_features(self.options),
            supervised_keys=None,
            homepage=_HOMEPAGE,
            metadata=tfds.core.MetadataDict(),
        )

    def _split_generators(self, dl_manager: tfds.download.DownloadManager):
        # Beam workers may start in another directory (or on another machine): absolute paths.
        root = dl_manager.manual_dir
        index = tc.index_capture(epath.Path(root).resolve() if self._use_beam else root)
        if index.calibration is None:
            raise tc.FormatError(tc.calibration_path(index.root), None, "file not found")
        members, skipped = {}, {}
        for split in protocol.PROTOCOL:
            present, skipped[split] = protocol.select_sequences(index, split)
            if present:
                members[split] = present
        if not members:
            raise ValueError(
                f"{index.root}: no sequence of the paper's protocol found (present: "
                f"{[protocol.sequence_label(e) for e in index.sequences]}); see "
                "MANUAL_DOWNLOAD_INSTRUCTIONS for the expected layout"
            )
        uses = collections.Counter(
            protocol.sequence_label(e) for entries in members.values() for e in entries
        )
        # Every file the build reads, checked before any is processed: bad input fails here.
        validate.validate_build(
            index, [e for entries in members.values() for e in entries], self.options
        )
        # Scratch inside tfds's incomplete directory: an interrupted build leaves it only there.
        # Each subject's skeleton from its range-of-motion takes, before any sequence is built.
        subject_skeletons = skeletons.subject_skeletons(
            index, {e.subject for entries in members.values() for e in entries}
        )
        if self._use_beam:
            self._beam_build = _sequence_build(
                index.calibration, subject_skeletons, self.options, members,
                epath.Path(self.data_dir).resolve() / "reports",
            )  # fmt: skip
        else:
            self._store = pool.SequenceStore(
                index.calibration,
                subject_skeletons,
                self.options,
                epath.Path(self.data_dir) / "scratch",
                uses,
                num_workers=self._num_workers,
                centres_dir=(None if self._shared_centres_dir is None
                             else Path(self._shared_centres_dir)),
            )
        self._skipped = skipped
        numbers = self.options.camera_numbers(index.num_cameras)  # read_rig checked it
        self.info.metadata.update(
            metadata.options_metadata(self.options, numbers, index.num_cameras)
        )
        return {split: self._generate_examples(split, members[split]) for split in members}

    def _generate_examples(self, split: str, entries: list[tc.SequenceEntry]):
        """(key, example) for every frame of every sequence of ``split``: a generator on the
        pool path, a ``beam.PTransform`` of them on the Beam path (``beam_build``)."""
        if self._beam_build is not None:
            from data_pipelines.total_capture import beam_build

            return beam_build.SplitExamples(
                self._beam_build, [protocol.sequence_label(e) for e in entries]
            )
        return self._pool_examples(split, entries)

    def _pool_examples(self, split: str, entries: list[tc.SequenceEntry]):
        """Yields (key, example) for every frame of every sequence of ``split``, built by the
        pool; the metadata gets the reports of the sequences built so far."""
        assert self._store is not None, "_split_generators creates the store"
        for built in self._store.iter_built(entries, desc=split):
            yield from sequence.frame_examples(built)
        self.info.metadata.update(metadata.build_summary(self._store.reports, self._skipped))

    def _process_pipeline_result(self, pipeline_result) -> None:
        """After the Beam pipeline ran: the metadata gets every sequence's report, as the
        workers wrote them (``beam_build.read_reports``), as the pool path's does."""
        from data_pipelines.total_capture import beam_build

        del pipeline_result
        build = self._beam_build
        reports = beam_build.read_reports(build.reports_dir, build.labels)
        self.info.metadata.update(metadata.build_summary(reports, self._skipped))

    def download_and_prepare(self, *, download_config=None, **kwargs):
        """As tfds's, under the config directory's lock, after clearing what killed builds left;
        a rebuild of a finished version is built beside it and swapped in when finished."""
        download_config = download_config or tfds.download.DownloadConfig()
        publish.require_local(self.data_dir, "data_dir")
        if download_config.manual_dir is not None:
            publish.require_local(download_config.manual_dir, "manual_dir")
        final = epath.Path(self.data_dir)
        with publish.build_lock(final.parent):
            publish.clear_leftovers(final)
            mode = tfds.download.GenerateMode(download_config.download_mode)
            if not (mode.overwrite_dataset and final.exists()):
                super().download_and_prepare(download_config=download_config, **kwargs)
                return
            # tfds builds wherever ``_data_dir`` points (it does the same for its own temporary
            # directory); the finished version stays untouched until the swap.
            saved, self._data_dir = self._data_dir, str(publish.staging_path(final))
            try:
                super().download_and_prepare(download_config=download_config, **kwargs)
            finally:
                self._data_dir = saved
            publish.swap_in(publish.staging_path(final), final)
            self.info.update_data_dir(self.data_dir)

    def _download_and_prepare(self, dl_manager, download_config):
        self._use_beam = beam_requested(download_config)
        # Whatever happens, the scratch space and the Beam workers' reports go before tfds
        # renames its directory into place.
        try:
            super()._download_and_prepare(dl_manager, download_config)
        finally:
            if self._store is not None:
                self._store.close()
                self._store = None
            if self._beam_build is not None:
                publish.remove_tree(self._beam_build.reports_dir)
                self._beam_build = None


def build_order(names: list[str]) -> list[str]:
    """Config ``names`` in the order one command builds them: those whose output is crops last.
    The others read the mattes anyway, so the centres they find (``sequence.SharedCentres``)
    spare the crops configs all matting."""
    output = {c.name: c.options.output for c in Builder.BUILDER_CONFIGS}
    return sorted(names, key=lambda name: output[name] == "crops")


class SequenceBuilder:
    """One sequence of a capture at a time, built as a build of this dataset builds each, outside
    tfds: for benchmarks and tools that time or inspect one sequence's build.

    ``build`` runs the function that the pool and Beam paths run on every sequence
    (``sequence.build_sequence``: read and align the streams, matte, find the performer, the PVH,
    mattes or crops, the scratch arrays) and ``examples`` the one that turns what it built into
    the dataset's examples (``sequence.frame_examples``). The subjects' skeletons are measured
    when it is made, as a build measures them before its first sequence, so ``build`` is one
    sequence's work alone. Nothing is validated first (``validate.validate_build``), and nothing
    is written but each ``build``'s ``out_dir``.

    Args:
      capture: a capture root in the layout of ``MANUAL_DOWNLOAD_INSTRUCTIONS``.
      options: the build options, e.g. a config's of ``Builder.BUILDER_CONFIGS``.
      subjects: the subjects whose sequences will be built (default: every subject the capture
        has); their skeletons are measured on their range-of-motion takes.

    Raises ``FormatError`` naming the file when the capture has no ``calibration.cal`` or a
    skeleton's take is corrupt.
    """

    def __init__(self, capture: str | os.PathLike, options: BuildOptions,
                 subjects: Iterable[int] | None = None):
        self.index = tc.index_capture(capture)
        if self.index.calibration is None:
            raise tc.FormatError(tc.calibration_path(self.index.root), None, "file not found")
        self.options = options
        if subjects is None:
            subjects = {e.subject for e in self.index.sequences}
        self._skeletons = skeletons.subject_skeletons(self.index, subjects)

    def build(self, entry: tc.SequenceEntry, out_dir: str | os.PathLike) -> sequence.BuiltSequence:
        """Builds ``entry`` (a sequence of ``self.index``) into ``out_dir`` (created, in an
        existing parent): one ``<key>.npy`` (T, ...) per per-frame key of the examples
        (``BuiltSequence.directory``). KeyError naming the subject when it is not among
        ``subjects``; otherwise the errors of ``sequence.build_sequence``."""
        if entry.subject not in self._skeletons:
            raise KeyError(f"s{entry.subject}: not among the subjects this SequenceBuilder "
                           f"measured ({sorted(self._skeletons)})")
        return sequence.build_sequence(entry, self.index.calibration,
                                       self._skeletons[entry.subject], self.options,
                                       Path(out_dir))

    def with_options(self, options: BuildOptions) -> SequenceBuilder:
        """A ``SequenceBuilder`` of the same capture and skeletons that builds under ``options``
        (configs compared on one capture measure the skeletons once)."""
        other = copy.copy(self)
        other.options = options
        return other

    @staticmethod
    def examples(built: sequence.BuiltSequence) -> Iterator[tuple[str, dict[str, Any]]]:
        """(key, example) for every frame of ``built``, in frame order: the dataset's records."""
        return sequence.frame_examples(built)


def beam_requested(download_config: tfds.download.DownloadConfig) -> bool:
    """Whether the build runs on Apache Beam: it was given a Beam runner or pipeline options."""
    return download_config.beam_runner is not None or download_config.beam_options is not None


def _sequence_build(
    calibration, subject_skeletons, options: BuildOptions, members, reports_dir
) -> Any:
    """The Beam path's ``beam_build.SequenceBuild``: one job per distinct sequence of the splits
    ``members`` (split → entries), in the order the splits list them."""
    try:
        from data_pipelines.total_capture import beam_build
    except ImportError as e:
        raise ImportError(
            "the build was given Beam pipeline options or a runner, but apache_beam does not "
            "import; install the beam extra (pip install -c constraints.txt -e '.[beam]') or "
            f"build without them ({e})"
        ) from e
    jobs = {}
    for entries in members.values():
        for e in entries:
            jobs.setdefault(
                protocol.sequence_label(e),
                beam_build.SequenceJob(e, calibration, subject_skeletons[e.subject], options),
            )
    return beam_build.SequenceBuild(jobs.values(), reports_dir)
