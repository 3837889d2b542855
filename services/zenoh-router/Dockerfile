# Zenoh router of a hetslam deployment: a Python Zenoh session in router mode (hetslam.services.router), the same Zenoh release as the services.
# Built by compose.yaml from the repository root:  docker compose build router
# BASE_IMAGE: any Debian-based Python 3.11 image; docker/base-image.sh makes one without a registry.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

# Down to the package install, every hetslam image has the same layers: built and stored once.
ENV PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/hetslam PATH=/opt/hetslam/bin:$PATH
# PoCL (OpenCL on the CPU) links each kernel it compiles with ld against libc and libgcc: without
# binutils, libc6-dev and libgcc-N-dev (N: the base's GCC) a worker dies on its first job. Debian's
# pocl-opencl-icd (PoCL 3.1, LLVM 15) serves CPUs newer than pyopencl's bundled PoCL (LLVM 14) knows:
# on a Zen 5 the bundled one builds no kernel, and the worker and the tracker had numpy only.
RUN pocl_pkgs="binutils libc6-dev libgcc-$(dpkg-query -W -f='${Source}' libgcc-s1 | sed 's/^gcc-//')-dev pocl-opencl-icd" \
 && if ! dpkg -s $pocl_pkgs >/dev/null 2>&1; then apt-get update && apt-get install -y --no-install-recommends $pocl_pkgs \
        && rm -rf /var/lib/apt/lists/*; fi \
 && python3 -m venv /opt/hetslam \
 && useradd --system --uid 10001 --user-group --create-home --home-dir /home/hetslam hetslam \
 && install -d -o hetslam -g hetslam /data /etc/hetslam
# Dependencies only (from pyproject.toml), before the source: a code change does not reinstall them.
ARG EXTRAS=services
COPY pyproject.toml docker/pyproject_deps.py docker/constraints.txt /tmp/hetslam-deps/
RUN python /tmp/hetslam-deps/pyproject_deps.py /tmp/hetslam-deps/pyproject.toml "$EXTRAS" > /tmp/hetslam-deps/requirements.txt \
 && pip install -r /tmp/hetslam-deps/requirements.txt -c /tmp/hetslam-deps/constraints.txt \
 && rm -rf /tmp/hetslam-deps
# The hetslam package itself (not editable; its dependencies are already there).
COPY pyproject.toml README.md /tmp/hetslam-src/
COPY src /tmp/hetslam-src/src
RUN pip install --no-deps /tmp/hetslam-src && rm -rf /tmp/hetslam-src

COPY services/zenoh-router/config.yaml /etc/hetslam/router.yaml
USER hetslam
WORKDIR /home/hetslam
EXPOSE 7447
# The router answers on its TCP endpoint once its session is open.
HEALTHCHECK --interval=5s --timeout=5s --start-period=20s --retries=3 \
    CMD ["python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 3).close()"]
CMD ["python", "-m", "hetslam.services.router", "--config", "/etc/hetslam/router.yaml"]
