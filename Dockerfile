# dexdash evaluation service, CPU image.
FROM python:3.11-slim-bookworm

# Headless OpenGL for MuJoCo (EGL, with OSMesa as fallback) and ffmpeg for videos.
RUN apt-get update \
    && apt-get install -y --no-install-recommends \
        libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri libgles2 libosmesa6 ffmpeg \
    && rm -rf /var/lib/apt/lists/*

# The CPU build of torch, installed before the project so pip keeps it.
RUN pip install --no-cache-dir torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

WORKDIR /app
COPY pyproject.toml README.md ./
COPY dexdash ./dexdash
COPY web ./web
# Extras, e.g. docker build --build-arg EXTRAS="[ray]" . for the head and worker images of
# a Ray cluster (KubeRay); pin Ray to the cluster's version if it differs.
ARG EXTRAS=""
RUN pip install --no-cache-dir ".${EXTRAS}"

ENV MUJOCO_GL=egl
# 8000: the HTTP API and the dashboard; 8080: the viser live 3D viewer.
EXPOSE 8000 8080
# The job store and every job's files live under /app/runs: mount a volume there to keep them.
# Listening on 0.0.0.0 needs a token: docker run -e DEXDASH_TOKEN=... (or -e
# DEXDASH_INSECURE=1 when the published port stays on the host's loopback, -p 127.0.0.1:...).
CMD ["dexdash", "serve", "--host", "0.0.0.0"]
