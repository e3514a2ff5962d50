# The worker image of the total_capture build on Apache Beam (docs/scale.md, "Building the dataset
# on Apache Beam"): Beam's
# Python 3.11 SDK image at the pinned Beam version, with tcjax and its runtime dependencies at the
# versions of constraints.txt. Build it from the repository root:
#
#   docker build -f docker/beam-worker.Dockerfile -t REGISTRY/tcjax-beam:2.78.0 .
#
# and give it to the runner (Dataflow: sdk_container_image=…,sdk_location=container; Flink or
# Spark: environment_type=DOCKER,environment_config=…). The workers also need the capture and
# the data_dir at the launcher's POSIX paths (a shared or mounted file system). Not built on the
# development VM (it has no Docker daemon).
FROM apache/beam_python3.11_sdk:2.78.0

WORKDIR /opt/tcjax
COPY pyproject.toml constraints.txt README.md ./
COPY tcjax tcjax
COPY data_pipelines data_pipelines
RUN pip install --no-cache-dir -c constraints.txt '.[beam]'
