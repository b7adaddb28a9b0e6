# The PureACL localization service (CPU). Build from the repository root:
#   docker build -f docker/Dockerfile -t pureacl-service .
# The install steps are the README/Makefile ones (`make venv`), so CI exercises the same path.
FROM python:3.11-slim

# Optional: a CPU-only torch wheel index (e.g. https://download.pytorch.org/whl/cpu); empty = PyPI,
# exactly as in the README ("pip install torch==2.13.0").
ARG TORCH_INDEX_URL=""

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 OMP_NUM_THREADS=2 \
    PUREACL_DATA=/data ZENOH_ENDPOINT=tcp/zenoh-router:7447

RUN apt-get update && apt-get install -y --no-install-recommends libgomp1 && rm -rf /var/lib/apt/lists/* \
    && useradd --create-home --uid 10001 pureacl

WORKDIR /opt/pureacl
# dependencies first (cached layer), then the code with the shipped weights (pureacl/weights/*.pt)
COPY pyproject.toml README.md ./
COPY pureacl ./pureacl
COPY fusion ./fusion
COPY service ./service
RUN pip install --upgrade pip \
    && if [ -n "$TORCH_INDEX_URL" ]; then pip install torch==2.13.0 --index-url "$TORCH_INDEX_URL"; \
       else pip install torch==2.13.0; fi \
    && pip install -e ".[dev]"

COPY docker/service.docker.yaml /etc/pureacl/service.yaml
RUN mkdir -p /data /var/lib/pureacl && chown pureacl /data /var/lib/pureacl
USER pureacl
VOLUME ["/data", "/var/lib/pureacl"]

# healthy = the status queryable answers "health: ok" through the router
HEALTHCHECK --interval=15s --timeout=10s --start-period=60s --retries=3 \
    CMD python -m service.healthcheck --connect "$ZENOH_ENDPOINT" --instance svc-0 || exit 1

ENTRYPOINT ["pureacl"]
CMD ["serve", "--config", "/etc/pureacl/service.yaml"]
