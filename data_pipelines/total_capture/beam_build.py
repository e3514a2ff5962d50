"""The build on Apache Beam: one element per sequence, built by the pool's own per-sequence step.

tfds builds a split with Beam when ``_generate_examples`` returns a ``beam.PTransform``; the
builder does so when the build was given a Beam runner or pipeline options
(``DownloadConfig.beam_runner`` / ``beam_options``, which ``tfds build --beam_pipeline_options``
and ``python -m data_pipelines.total_capture --beam_pipeline_options`` set), and keeps its process
pool (``pool.SequenceStore``) otherwise. Both paths run ``pool.build_reporting(
sequence.build_sequence, ...)`` on each sequence and ``sequence.frame_examples`` on what it built,
so their examples are the same.

The pipeline (``SequenceBuild``): ``Create`` one ``SequenceJob`` per distinct sequence of the
build, ``Reshuffle`` (so the runner spreads them over its workers instead of running the small
``Create`` bundle in one), then ``build_examples`` in a worker, which yields every frame's
``(label, key, example)``. It is applied to the pipeline once; each split's ``SplitExamples``
keeps the labels of its sequences, so a sequence that two splits share (``test`` and
``test_seen``) is built once, as in the pool.

A worker builds its sequence in a scratch directory of its own (the worker's temporary
directory, removed when the sequence's examples are out), since Beam workers share no memory and
possibly no disk with the driver. The sequence's report (stream lengths, dropped frames, matte
source, skeleton source: ``BuiltSequence.report``) goes as a JSON file into the build's reports
directory, inside tfds's incomplete directory, which the driver reads after the pipeline has
run (``read_reports``) to fill the dataset's metadata as the pool path does.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import apache_beam as beam

from data_pipelines.total_capture import pool, scratch, sequence
from data_pipelines.total_capture.options import BuildOptions
from data_pipelines.total_capture.skeletons import SubjectSkeleton
from tcjax.data.protocol import sequence_label
from tcjax.formats import totalcapture as tc
from tcjax.streams.capture import read_rig
from tcjax.streams.volumes import matte_size
from tcjax.util import files


@dataclasses.dataclass(frozen=True)
class SequenceJob:
    """One element of the pipeline: what ``sequence.build_sequence`` needs for one sequence.

    Attributes:
      entry: the sequence as indexed on the driver (its paths must be readable by the workers).
      calibration: the capture's ``calibration.cal``.
      skeleton: the subject's skeleton (``skeletons.subject_skeletons``, computed on the driver).
      options: the config's build options.
    """

    entry: tc.SequenceEntry
    calibration: Path
    skeleton: SubjectSkeleton
    options: BuildOptions

    @property
    def label(self) -> str:
        """'s1/walking2'."""
        return sequence_label(self.entry)


def report_path(reports_dir: Path, label: str) -> Path:
    """The JSON file holding the report of sequence ``label`` ('s1/walking2') in ``reports_dir``."""
    return Path(reports_dir) / f"{label.replace('/', '_')}.json"


def check_scratch_space(job: SequenceJob, directory: Path) -> None:
    """OSError (ENOSPC) naming ``directory`` unless its filesystem can hold the job's scratch
    files (``scratch.scratch_bytes`` of its ``pool.expected_frames`` frames)."""
    numbers, cams = read_rig(job.calibration, job.options)
    hw = matte_size(int(cams[0].height), int(cams[0].width), job.options.matte_width)
    options = job.options
    needed = scratch.scratch_bytes(
        pool.expected_frames(job.entry), options.output, options.grid_size, hw, len(numbers)
    )
    scratch.check_free_space(directory, needed, f"{job.label}'s scratch files")


def build_examples(
    job: SequenceJob, reports_dir: Path, scratch_root: Path | None = None
) -> Iterator[tuple[str, str, dict[str, Any]]]:
    """In a Beam worker: builds one sequence and yields ``(label, key, example)`` for each of its
    frames, in frame order (``sequence.frame_examples``), after writing its report to
    ``report_path(reports_dir, label)``.

    The scratch arrays go to a fresh directory under ``scratch_root`` (default: the worker's
    temporary directory), removed once the last example is out or on any failure. Errors are
    ``pool.SequenceBuildError`` naming the sequence (and, for bad input, the file), as in the
    pool. A retried element rewrites the same report (the write is atomic).
    """
    work = Path(tempfile.mkdtemp(prefix="tcjax-beam-", dir=scratch_root))
    try:
        check_scratch_space(job, work)
        entry = job.entry
        built = pool.build_reporting(
            sequence.build_sequence, entry, job.calibration, job.skeleton, job.options,
            work / f"s{entry.subject}_{entry.sequence}",
        )  # fmt: skip
        files.write_json(report_path(reports_dir, built.label), built.report)
        for key, example in sequence.frame_examples(built):
            yield built.label, key, example
    finally:
        shutil.rmtree(work, ignore_errors=True)


def read_reports(reports_dir: Path, labels: Iterable[str]) -> dict[str, Mapping[str, Any]]:
    """label → report, as ``build_examples`` wrote them for ``labels``; RuntimeError naming the
    directory and the sequences whose reports are missing (a pipeline that lost an element)."""
    labels = sorted(set(labels))
    missing = [label for label in labels if not report_path(reports_dir, label).is_file()]
    if missing:
        raise RuntimeError(
            f"{reports_dir}: the Beam pipeline finished without the reports of {missing}; their "
            "sequences' examples may be missing too, so the build is not finished"
        )
    return {label: json.loads(report_path(reports_dir, label).read_text()) for label in labels}


def _keep(
    item: tuple[str, str, dict[str, Any]], labels: frozenset[str]
) -> Iterator[tuple[str, dict[str, Any]]]:
    label, key, example = item
    if label in labels:
        yield key, example


class SequenceBuild:
    """The build's sequences as one PCollection of ``(label, key, example)``, applied to a
    pipeline the first time a split asks for it (``SplitExamples``).

    Args:
      jobs: one per distinct sequence of the build.
      reports_dir: where the workers write the sequences' reports (shared with the driver).
    """

    def __init__(self, jobs: Iterable[SequenceJob], reports_dir: Path):
        self.jobs = list(jobs)
        self.reports_dir = Path(reports_dir)
        labels = [job.label for job in self.jobs]
        if len(set(labels)) != len(labels):
            raise ValueError(f"jobs: each sequence once, got {sorted(labels)}")
        self._built: dict[int, beam.PCollection] = {}

    @property
    def labels(self) -> list[str]:
        return [job.label for job in self.jobs]

    def examples(self, pipeline: beam.Pipeline) -> beam.PCollection:
        """The PCollection of every sequence's ``(label, key, example)`` in ``pipeline``."""
        if id(pipeline) not in self._built:
            self._built[id(pipeline)] = (
                pipeline
                | "CreateSequences" >> beam.Create(self.jobs)
                | "SpreadSequences" >> beam.Reshuffle()
                | "BuildSequences" >> beam.FlatMap(build_examples, self.reports_dir)
            )
        return self._built[id(pipeline)]


class SplitExamples(beam.PTransform):
    """A split's ``(key, example)`` PCollection: the frames of ``labels`` from ``build``."""

    def __init__(self, build: SequenceBuild, labels: Iterable[str]):
        super().__init__()
        self._build = build
        self._labels = frozenset(labels)
        unknown = self._labels - set(build.labels)
        if unknown:
            raise ValueError(f"labels: {sorted(unknown)} are not among the build's sequences")

    def expand(self, pbegin: beam.pvalue.PBegin) -> beam.PCollection:
        examples = self._build.examples(pbegin.pipeline)
        return examples | "KeepSplitSequences" >> beam.FlatMap(_keep, self._labels)
