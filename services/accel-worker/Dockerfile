# accel-worker: serves normalize / ransac_hf jobs over Zenoh (hetslam.services.accel_worker) on the OpenCL devices it finds (PoCL CPU here), CUDA with EXTRAS=services,cuda, numpy always.
# Built by compose.yaml from the repository root:  docker compose build accel-worker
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

# NVIDIA_OPENCL=1 (the GPU image): the NVIDIA runtime mounts NVIDIA's OpenCL driver into the
# container, and the OpenCL ICD loader finds it through this file.
ARG NVIDIA_OPENCL=0
RUN if [ "$NVIDIA_OPENCL" = 1 ]; then mkdir -p /etc/OpenCL/vendors && echo libnvidia-opencl.so.1 > /etc/OpenCL/vendors/nvidia.icd; fi
COPY services/accel-worker/config.yaml /etc/hetslam/worker.yaml
COPY services/accel-worker/worker.py /opt/hetslam/services/accel-worker/worker.py
USER hetslam
WORKDIR /home/hetslam
# One worker per container; its id is the container's host name (the short container id),
# unless HETSLAM_WORKER_WORKER_ID is set, so scaled replicas never share an id.
HEALTHCHECK --interval=10s --timeout=10s --start-period=30s --retries=3 \
    CMD ["sh", "-c", "exec python /opt/hetslam/services/accel-worker/worker.py --config /etc/hetslam/worker.yaml --check-health --worker-id \"${HETSLAM_WORKER_WORKER_ID:-$(hostname)}\""]
CMD ["sh", "-c", "exec python /opt/hetslam/services/accel-worker/worker.py --config /etc/hetslam/worker.yaml --worker-id \"${HETSLAM_WORKER_WORKER_ID:-$(hostname)}\""]
