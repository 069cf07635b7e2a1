# dynmarker ground station and headless display agent, one image for both.
#   docker compose up            # simulator + headless display, open http://localhost:8080/
# The same image runs `dynmarker-station run` against a real camera (see docker-compose.yml).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app

# Dependencies first, so a source change does not reinstall them.
COPY pyproject.toml README.md ./
RUN mkdir dynmarker && touch dynmarker/__init__.py \
    && pip install ".[mavlink]" \
    && pip uninstall -y dynmarker && rm -rf dynmarker build *.egg-info

# The package, the browser display and the protocol spec it serves, installed as a
# wheel is: the build copies display_web/ and protocol/ into the package (setup.py).
COPY setup.py MANIFEST.in ./
COPY dynmarker ./dynmarker
COPY display_web ./display_web
COPY protocol ./protocol
RUN pip install --no-deps . && rm -rf build *.egg-info

# Not root; 'video' lets a --device /dev/video0 camera be opened.
RUN useradd --create-home --uid 1000 dynmarker && usermod -aG video dynmarker \
    && mkdir -p /app/runs /config && chown dynmarker /app/runs
USER dynmarker

ENV DYNMARKER_PORT=8080
EXPOSE 8080

# The station answers HTTP on its port; compose overrides this per service.
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
    CMD python -c "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/' % os.environ.get('DYNMARKER_PORT', '8080'), timeout=2)"

CMD ["dynmarker-station", "--help"]
