# The swarmplan image: the control center (swarmplan serve) and the emulator (swarmplan emulate).
# Build: docker build -t swarmplan .   Run: docker compose up (see docker-compose.yml)
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app

# dependencies first (cached while only the sources change); torch 2.13.0 from the CPU index
COPY pyproject.toml constraints.txt README.md ./
COPY sim ./sim
COPY planner ./planner
COPY mavlink_bridge ./mavlink_bridge
COPY api ./api
COPY benchmarks ./benchmarks
RUN python -m pip install --extra-index-url https://download.pytorch.org/whl/cpu -c constraints.txt . \
    && python -c "import torch; assert torch.__version__.startswith('2.13.0'), torch.__version__"

RUN useradd --create-home --uid 10001 swarmplan && mkdir -p /data && chown swarmplan /data
USER swarmplan

ENV SWARMPLAN_DATABASE_URL=sqlite:////data/swarmplan.db \
    SWARMPLAN_HOST=0.0.0.0 \
    SWARMPLAN_PORT=8000 \
    SWARMPLAN_MAVLINK_URL=udpin://0.0.0.0:14550

EXPOSE 8000 14550/udp
VOLUME ["/data"]

HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
    CMD python -c "import urllib.request,sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=2).status == 200 else 1)"

CMD ["swarmplan", "serve", "--host", "0.0.0.0", "--port", "8000"]
