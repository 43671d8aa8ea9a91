# A Ray node image with ccalib installed: use it for the head and every worker node, so that
# `ray job submit -- ccalib run ...` finds the same code and dependencies everywhere.
#   docker build -t ccalib .
#   docker run --rm ccalib ccalib --help
FROM python:3.11-slim

ENV PIP_NO_CACHE_DIR=1 \
    PYTHONUNBUFFERED=1 \
    OMP_NUM_THREADS=1 \
    MKL_NUM_THREADS=1

# swig and a compiler build Box2D (LunarLander) where no wheel fits
RUN apt-get update \
 && apt-get install -y --no-install-recommends build-essential swig \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/ccalib
# every dependency at the version of requirements.lock (pip constraints: the lock pins, the
# pyproject ranges decide what is installed), so every node computes with the same libraries
COPY requirements.lock ./
# torch first, so its build is chosen here: pass --build-arg TORCH_PIP_ARGS="--index-url URL"
# with PyTorch's wheel index of the build you want (its CPU-only index gives a small image)
ARG TORCH_SPEC=torch==2.13.0
ARG TORCH_PIP_ARGS=""
RUN pip install -c requirements.lock $TORCH_PIP_ARGS "$TORCH_SPEC"

COPY pyproject.toml README.md alembic.ini ./
COPY ccalib ./ccalib
COPY workers ./workers
COPY service ./service
COPY migrations ./migrations
COPY experiments ./experiments
RUN pip install -c requirements.lock -e .

# Ray's ports: GCS 6379, dashboard / job submission 8265, client 10001
EXPOSE 6379 8265 10001
CMD ["ccalib", "--help"]
