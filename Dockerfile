# OpenCPM server image. Built by docker-compose.yml; runs `opencpm serve`, which applies the
# database migrations, ensures an administrator exists, then serves on port 8000 (one worker:
# the device manager in that process owns the serial ports).

# --- frontend (built only if the repository has one) ---------------------------------------
FROM node:20-bookworm-slim AS frontend
WORKDIR /src
COPY . .
RUN if [ -f frontend/package.json ]; then \
        cd frontend && (if [ -f package-lock.json ]; then npm ci --no-audit --no-fund; \
                        else npm install --no-audit --no-fund; fi) && npm run build; \
    fi; \
    mkdir -p /src/frontend/dist

# --- backend --------------------------------------------------------------------------------
FROM python:3.11-slim-bookworm
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    OPENCPM_HOST=0.0.0.0 \
    OPENCPM_PORT=8000 \
    OPENCPM_DATA_DIR=/data \
    OPENCPM_MIGRATIONS_DIR=/app/migrations \
    OPENCPM_FRONTEND_DIR=/app/frontend/dist
WORKDIR /app

# Pinned dependencies first: this layer is reused until the lock file changes.
COPY backend/requirements.lock backend/requirements.lock
RUN pip install -r backend/requirements.lock

COPY backend/ backend/
COPY migrations/ migrations/
COPY --from=frontend /src/frontend/dist frontend/dist
RUN pip install --no-deps ./backend

# An unprivileged user in the `dialout` group, which owns /dev/ttyUSB* and /dev/ttyACM*.
RUN useradd --system --create-home --groups dialout opencpm \
    && mkdir -p /data && chown opencpm /data
USER opencpm
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=10s --timeout=5s --start-period=20s --retries=5 \
    CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4)"

CMD ["opencpm", "serve"]
