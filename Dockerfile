# flatten-service: the REST API (uvicorn) with its pool of flattening worker processes.
#   docker build -t flatten-service .
#   docker run --init -p 8000:8000 flatten-service
# Extras: fast (the CHOLMOD wheels), service (FastAPI, uvicorn), export (DXF/SVG/PNG writers),
# distributed (the Dask client, and the `dask` CLI: the same image runs the scheduler and
# the workers of compose.yaml),
# plus CHOLMOD through scikit-sparse 0.4.16 on Debian bookworm's SuiteSparse with OpenBLAS,
# which flatten_core.solve takes first for large systems when it is there (docs/methods.md).
# The base is pinned to bookworm: scikit-sparse 0.4.16 builds against its SuiteSparse 5.12.
# One uvicorn process is right: it owns the worker pool (FLATTEN_WORKERS, default: the
# container's cores); uvicorn --workers N would start N pools.

FROM python:3.11-slim-bookworm AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN apt-get update \
 && apt-get install -y --no-install-recommends build-essential libsuitesparse-dev \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY pyproject.toml README.md ./
COPY flatten_core ./flatten_core
COPY service ./service
RUN python -m venv /opt/venv \
 && /opt/venv/bin/pip install --upgrade pip \
 && /opt/venv/bin/pip install ".[fast,service,export,distributed,postgres]" \
 && /opt/venv/bin/pip install "scikit-sparse==0.4.16"

FROM python:3.11-slim-bookworm
# The run-time halves of the build's system libraries: CHOLMOD and an optimised BLAS
# (flatten_core.solve picks scikit-sparse first only when that BLAS is loaded).
RUN apt-get update \
 && apt-get install -y --no-install-recommends libcholmod3 libopenblas0-pthread \
 && rm -rf /var/lib/apt/lists/*
# A numeric UID (runAsNonRoot can check it) with a home: matplotlib keeps its font cache
# in MPLCONFIGDIR, built once here instead of by every worker at its first picture.
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    FLATTEN_DATA_DIR=/data \
    HOME=/home/flatten \
    MPLCONFIGDIR=/home/flatten/.config/matplotlib \
    NUMBA_CACHE_DIR=/home/flatten/.cache/numba
RUN groupadd --system --gid 10001 flatten \
 && useradd --system --uid 10001 --gid 10001 --create-home --home-dir /home/flatten \
      --shell /usr/sbin/nologin flatten \
 && mkdir /data && chown 10001:10001 /data
VOLUME /data
COPY --from=build /opt/venv /opt/venv
USER 10001:10001
RUN mkdir -p "$MPLCONFIGDIR" && python -c "import matplotlib.font_manager"
# numba's kernels compiled once into NUMBA_CACHE_DIR (the venv is not the user's to write),
# so a new container's first request does not spend its seconds compiling them.
RUN cd /home/flatten && python -m service.work
WORKDIR /home/flatten
EXPOSE 8000
# Liveness only: /readyz answers 503 while the pool is full, which is load, not ill health.
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
  CMD ["python", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status != 200)"]
CMD ["uvicorn", "--factory", "service.app:create_app", "--host", "0.0.0.0", "--port", "8000", "--timeout-graceful-shutdown", "30"]
